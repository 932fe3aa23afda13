"""Shading, a capability a mode declares in its registry entry (Mode.shading = Shading(...)):
Blinn-Phong by the volume's gradient, lit by a headlight or the scene's lights. The registry adds
its properties to the mode's, packs its uniform members and draws its panel rows (modes/__init__.py);
the mode's GLSL reads them as Style.lighting and Style.shading (march_common.glsl blinn_phong,
shade_sample; numpy twin reference/shading.py). Also the scene's lights as the uniform block holds
them. bpy-free."""

from dataclasses import dataclass
import math

import numpy as np

from ..constants import MAX_LIGHTS

LIGHT_PROPERTIES = ("light_source", "ambient", "diffuse", "specular", "shininess")


@dataclass(frozen=True)
class Shading:
    """How a mode shades (the lighting capability's switches)."""
    switch: bool = True             # the style's `shade` turns it on; False: always shaded, no switch
    gradient_opacity: bool = True   # the style's gradient_opacity may modulate the sample's opacity too:
                                    # both run per sample in shade_sample, compiled in (WITH_SHADING)
                                    # only where the style shades or modulates

    @property
    def properties(self):
        """The MIDA_RegionStyle properties it reads."""
        return (("shade",) if self.switch else ()) + LIGHT_PROPERTIES + \
            (("gradient_opacity",) if self.gradient_opacity else ())

    def shaded(self, style):
        return bool(style.shade) if self.switch else True

    def features(self, style):
        """WITH_SHADING where shade_sample has work: the style shades or modulates its opacity."""
        if self.gradient_opacity and (self.shaded(style) or style.gradient_opacity > 0.0):
            return {"WITH_SHADING"}
        return set()

    def pack(self, style):
        """The uniform members: lighting = (shaded, gradient-opacity weight, scene lights, 0),
        shading = (ambient, diffuse, specular, shininess)."""
        weight = float(style.gradient_opacity) if self.gradient_opacity else 0.0
        return {"lighting": [1.0 if self.shaded(style) else 0.0, weight,
                             1.0 if style.light_source == "SCENE" else 0.0, 0.0],
                "shading": [style.ambient, style.diffuse, style.specular, max(style.shininess, 1.0)]}

    def draw(self, layout, style):
        """Its rows of the style panel, after the mode's own."""
        if self.switch:
            layout.prop(style, "shade")
        if self.shaded(style):
            col = layout.column(align=True)
            for name in LIGHT_PROPERTIES:
                col.prop(style, name)
        if self.gradient_opacity:
            layout.prop(style, "gradient_opacity", slider=True)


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

