"""Shading, a capability a mode declares in its registry entry (Mode.shading = Shading(...)):
Blinn-Phong by the volume's gradient, lit by a headlight or the scene's lights. The registry adds
its properties to the mode's, packs its uniform members and draws its panel rows (modes/__init__.py);
the mode's GLSL reads them as Style.lighting and Style.shading (march_common.glsl blinn_phong,
shade_sample; numpy twin reference/shading.py). Also the scene's lights as the uniform block holds
them. bpy-free."""

from dataclasses import dataclass
import math

import numpy as np

from ..constants import (GRADIENT_FULL_OPACITY, LUT_SIZE, MAX_LIGHTS, OPAQUE_TRANSMITTANCE, TF2D_GRADIENT_MAX,
                         TF2D_SIZE)

LIGHT_PROPERTIES = ("light_source", "ambient", "diffuse", "specular", "shininess")
# Shadows and ambient occlusion (the illumination volume, engine/illumination.py): default off
ILLUMINATION_PROPERTIES = ("shadow_strength", "ao_strength", "ao_radius")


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
        return (("shade",) if self.switch else ()) + LIGHT_PROPERTIES + ILLUMINATION_PROPERTIES + \
            (("gradient_opacity",) if self.gradient_opacity else ())

    def shaded(self, style):
        return bool(style.shade) if self.switch else True

    def illuminated(self, style):
        """Whether the style's shading reads the illumination volume: shaded, with shadows from its scene
        lights or ambient occlusion."""
        return self.shaded(style) and (shadows(style) or occlusion(style))

    def features(self, style):
        """WITH_SHADING where shade_sample has work: the style shades or modulates its opacity;
        WITH_ILLUMINATION where its shading reads the illumination volume; WITH_SCENE_LIGHTS where it is
        lit by the scene's lights (march_common.glsl blinn_phong_shadowed's loop over them)."""
        names = set()
        if self.gradient_opacity and (self.shaded(style) or style.gradient_opacity > 0.0):
            names.add("WITH_SHADING")
        if self.shaded(style) and style.light_source == "SCENE":
            names.add("WITH_SCENE_LIGHTS")
        if self.illuminated(style):
            names.add("WITH_ILLUMINATION")
        return names

    def pack(self, style):
        """The uniform members: lighting = (shaded, gradient-opacity weight, scene lights, 0),
        shading = (ambient, diffuse, specular, shininess)."""
        weight = float(style.gradient_opacity) if self.gradient_opacity else 0.0
        members = {"lighting": [1.0 if self.shaded(style) else 0.0, weight,
                                1.0 if style.light_source == "SCENE" else 0.0, 0.0],
                   "shading": [style.ambient, style.diffuse, style.specular, max(style.shininess, 1.0)]}
        if self.illuminated(style):     # (zeros otherwise, as the frame fills a member nobody packs)
            members["illumination"] = [float(style.shadow_strength) if shadows(style) else 0.0,
                                       float(style.ao_strength) if occlusion(style) else 0.0, 0.0, 0.0]
        return members

    def draw(self, layout, style):
        """Its rows of the style panel, after the mode's own."""
        if self.switch:
            layout.prop(style, "shade")
        if self.shaded(style):
            col = layout.column(align=True)
            for name in LIGHT_PROPERTIES:
                col.prop(style, name)
            col = layout.column(align=True)
            col.prop(style, "shadow_strength", slider=True)
            col.prop(style, "ao_strength", slider=True)
            col.prop(style, "ao_radius")
        if self.gradient_opacity:
            layout.prop(style, "gradient_opacity", slider=True)


def shadows(style):
    """Whether the style's scene lights cast shadows (the headlight casts none: its shadows lie behind
    what it lights, seen from where it stands)."""
    return style.shadow_strength > 0.0 and style.light_source == "SCENE"


def occlusion(style):
    """Whether the style's ambient term (and headlight) is occluded."""
    return style.ao_strength > 0.0 and style.ao_radius > 0.0


@dataclass(frozen=True)
class Extinction:
    """What a style's samples absorb of the light that passes them, per world unit (the medium of the
    shadows and the occlusion; a mode's entry gives it: Mode.extinction). A table over the style's
    normalised value f = (v - low) inv_w in [0, 1] (LUT_SIZE texels, the first at f = 0, linear between
    texel centres, as ramp_at) by the gradient's magnitude in fractions of the range per voxel over
    0 .. TF2D_GRADIENT_MAX (TF2D_SIZE rows, or one row where the gradient does not change it); 0 below
    the range (f < 0), `above` over it (f > 1)."""
    table: np.ndarray              # (1 or TF2D_SIZE, LUT_SIZE) float32, per world unit
    low: float
    inv_w: float
    above: float = 0.0
    labels: bool = False           # the label map's medium instead (the Label Colours mode): each voxel's
                                   # shown label's opacity as opacity_extinction (the table is unused)


def opacity_extinction(alpha, voxel_edge):
    """The extinction per world unit of an opacity alpha per voxel edge (MIDA, the isosurface): a sample
    of that opacity lets 1 - alpha through over a voxel edge; an opacity of 1 lets
    OPAQUE_TRANSMITTANCE through."""
    return -np.log(np.maximum(1.0 - np.asarray(alpha, np.float64), OPAQUE_TRANSMITTANCE)) / voxel_edge


def gradient_axis():
    """The gradient magnitudes of the table's rows (fractions of the range per voxel)."""
    return np.linspace(0.0, TF2D_GRADIENT_MAX, TF2D_SIZE)


def gradient_factor(weight):
    """shade_sample's gradient-opacity factor at the table's rows, (TF2D_SIZE, 1); None at weight 0."""
    if weight <= 0.0:
        return None
    return ((1.0 - weight) + weight * np.minimum(gradient_axis() / GRADIENT_FULL_OPACITY, 1.0))[:, None]


def value_axis():
    return np.linspace(0.0, 1.0, LUT_SIZE)


def light_count(lights):
    """How many of the scene's lights the block holds (its lights member, and the SCENE_LIGHT_COUNT define
    of a variant with WITH_SCENE_LIGHTS)."""
    return min(len(lights), MAX_LIGHTS)


def light_uniforms(lights):
    """The block's lights, light_pos, light_color, light_dir members for at most MAX_LIGHTS lights."""
    pos, color, direction = (np.zeros((MAX_LIGHTS, 4)) for _ in range(3))
    used = list(lights)[:light_count(lights)]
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

