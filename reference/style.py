"""Region styles and the per-style constants that the shader and the reference share."""

from dataclasses import dataclass

import numpy as np

# Brightness compensation defaults (DESIGN.md, thesis eq. 3.4):
# base' = base * (k * r / R + floor). Measured on the MNI T1 demo scan (mean
# brightness of the brain's pixels, MIDA, white base): without compensation a
# wide range (30-235) gives 0.59 and a narrow one (185-235) 0.49; k = 1 lifts
# the wide range to 1.06 with 76% of the pixels clipped. k = 0.5 keeps the
# thesis's correction for wide ranges without blowing them out.
DEFAULT_COMPENSATION = 0.5
DEFAULT_FLOOR = 1.0
# The compensation is MIDA's (its accumulation dims as the range widens); a MIP does not dim, and at
# gain 1.25 (k = 0.5 on a wide range) 86-90% of the MNI brain's pixels clip at 250/255 or more at
# gamma +1 (range 90-220, white). So the compensation fades out over MIDA's MIP part (gamma > 0):
# the MIP colour's gain goes from the compensation gain at gamma 0 to MIP_GAIN at gamma +1, where
# the top of the range is 0.9 of the base colour (243/255 for white) and the MIP end keeps its
# internal structure (0% of those pixels at 250/255; at gain 1 still 73%: the data's maxima
# cluster at the top of the range). The MIP mode draws at MIP_GAIN too.
MIP_GAIN = 0.9


@dataclass
class RegionStyle:
    low: float = 0.0
    high: float = 1.0
    base_color: tuple = (1.0, 1.0, 1.0)
    gamma: float = 0.0            # -1 DVR, 0 MIDA, +1 MIP
    opacity: float = 1.0          # opacity scale
    compensation: float = DEFAULT_COMPENSATION
    compensation_floor: float = DEFAULT_FLOOR
    mode: str = "mida"            # the mode that draws it: its entry in the registry (modes/)
    iso_value: float = 0.5        # isosurface: the value of the surface, data units
    absorption: float = 1000.0    # DVR: absorption per world unit at ramp opacity 1 (1/mm at 0.001 units/mm)
    shade: bool = False           # MIDA, DVR: Blinn-Phong shading of the sample colour (the isosurface always)
    light_source: str = "HEADLIGHT"   # or "SCENE": the scene's light objects (the headlight when it has none)
    ambient: float = 0.3
    diffuse: float = 0.7
    specular: float = 0.2
    shininess: float = 24.0
    gradient_opacity: float = 0.0     # 0..1: opacity modulated by the gradient magnitude
    shadow_strength: float = 0.0  # 0..1: the scene lights' contribution times mix(1, transmittance, this)
    ao_strength: float = 0.0      # 0..1: the ambient (and headlight) term times mix(1, occlusion, this)
    ao_radius: float = 0.01       # the ambient occlusion's reach, world units (1 cm at 0.001 units/mm)
    tf2d: tuple = ()              # 2D TF rectangles: (value low, high, gradient low, high, r, g, b, opacity)
    use_ramp: bool = False        # MIDA: the ramp's colour in place of the base colour
    ramp: tuple = ()              # colour ramp: (position in [0, 1] over the range, r, g, b, opacity), sorted;
                                  # empty: from transparent at low to base_color, opaque, at high
    density: float = 1000.0       # cinematic: extinction per world unit at ramp opacity 1 (as DVR's absorption)
    anisotropy: float = 0.0       # cinematic: Henyey-Greenstein g, -1 back .. 0 isotropic .. +1 forward scattering
    max_bounces: int = 4          # cinematic: scattering events of a path at most
    surface: float = 0.0          # cinematic: Kroes' gradient factor, 0 phase function only .. 1 a surface BRDF
                                  # wherever the gradient is strong (hybrid scattering)
    surface_specular: float = 0.2     # cinematic: the surface BRDF's Blinn-Phong share (Lambert's: 1 - it)
    surface_shininess: float = 24.0   # and the lobe's exponent

    @property
    def visible(self):
        return self.high > self.low

    def inverse_width(self):
        return 1.0 / (self.high - self.low) if self.visible else 0.0

    def compensation_gain(self, data_min, data_max):
        """k * r / R + floor."""
        full = max(data_max - data_min, 1e-12)
        return self.compensation * max(self.high - self.low, 0.0) / full + self.compensation_floor

    def mip_ratio(self, data_min, data_max):
        """The MIP colour's gain over the accumulated colour's: the compensation gain fading to
        MIP_GAIN as gamma goes from 0 to +1."""
        gain = max(self.compensation_gain(data_min, data_max), 1e-12)
        share = min(max(self.gamma, 0.0), 1.0)
        return ((1.0 - share) * gain + share * MIP_GAIN) / gain

    def compensated_color(self, data_min, data_max):
        """base' = base * (k * r / R + floor)."""
        return np.asarray(self.base_color, dtype=np.float64) * self.compensation_gain(data_min, data_max)

    def ramp_points(self):
        """The colour ramp's points, (position, r, g, b, opacity), sorted by position."""
        if self.ramp:
            return tuple(sorted((tuple(map(float, p)) for p in self.ramp), key=lambda p: p[0]))
        r, g, b = map(float, self.base_color)
        return ((0.0, r, g, b, 0.0), (1.0, r, g, b, 1.0))


# The defaults of a style, which props.py's MIDA_RegionStyle gives its properties: one home.
STYLE_DEFAULTS = RegionStyle()


@dataclass
class Light:
    """A scene light as the shading sees it (engine/snapshot.py reads them from the depsgraph)."""
    kind: str                     # 'SUN', 'POINT' or 'SPOT'
    position: tuple               # world
    direction: tuple              # unit, the way it shines (the object's -Z axis)
    color: tuple
    energy: float                 # sun: strength; point, spot: power (W)
    spot_size: float = 0.0        # spot: the cone's full angle (radians)
    spot_blend: float = 0.0
    size: float = 0.0             # its shadows' softness: sun, its angular diameter (radians); point, spot
                                  # and area, its radius (world units)
    area_u: tuple = ()            # area: half its extent along its local x (world vector); () for the others
    area_v: tuple = ()            # and along its local y (it shines along -z, the cross product's opposite)
    area_disk: bool = False       # area: a disk or ellipse within those half axes, not a rectangle
