"""What the shading modes (MIDA, DVR, isosurface) pack and draw for their Blinn-Phong shading, and
the scene's lights as the uniform block holds them. bpy-free; the GLSL is march_common.glsl
(blinn_phong, shade_sample), the numpy twin reference/shading.py."""

import math

import numpy as np

from ..constants import MAX_LIGHTS

PROPERTIES = ("shade", "light_source", "ambient", "diffuse", "specular", "shininess", "gradient_opacity")


def features(style):
    """WITH_SHADING where the style shades or modulates its opacity by the gradient."""
    return {"WITH_SHADING"} if style.shade or style.gradient_opacity > 0.0 else set()


def coefficients(style):
    return [style.ambient, style.diffuse, style.specular, max(style.shininess, 1.0)]


def params(style, first=0.0, shaded=None):
    """(first, shaded, gradient-opacity weight, scene lights): a shading mode's params member."""
    shaded = style.shade if shaded is None else shaded
    return [first, 1.0 if shaded else 0.0, float(style.gradient_opacity),
            1.0 if style.light_source == "SCENE" else 0.0]


def light_uniforms(lights):
    """The block's lights, light_pos, light_color, light_dir members for at most MAX_LIGHTS lights."""
    pos, color, direction = (np.zeros((MAX_LIGHTS, 4)) for _ in range(3))
    used = list(lights)[:MAX_LIGHTS]
    for i, light in enumerate(used):
        d = np.asarray(light.direction, np.float64)
        c = np.asarray(light.color, np.float64) * light.energy
        if light.kind == 'SUN':
            pos[i] = [*(-d), 0.0]
            color[i, :3] = c
        else:
            pos[i] = [*light.position, 1.0 if light.kind == 'POINT' else 2.0]
            color[i, :3] = c / (4.0 * math.pi ** 2)
            if light.kind == 'SPOT':
                cos_half = math.cos(light.spot_size / 2.0)
                color[i, 3] = cos_half
                direction[i] = [*d, max(light.spot_blend * (1.0 - cos_half), 1e-6)]
    # flat: pack_block would take a (4, 4) array for a mat4 and transpose it
    return {"lights": [float(len(used)), 0.0, 0.0, 0.0], "light_pos": pos.ravel(), "light_color": color.ravel(),
            "light_dir": direction.ravel()}


def draw(layout, style, always=False):
    """The shading rows of a style's panel (always: the mode always shades, no switch)."""
    if not always:
        layout.prop(style, "shade")
    if always or style.shade:
        col = layout.column(align=True)
        col.prop(style, "light_source")
        col.prop(style, "ambient")
        col.prop(style, "diffuse")
        col.prop(style, "specular")
        col.prop(style, "shininess")
    if not always:
        layout.prop(style, "gradient_opacity", slider=True)
