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
    use_ramp: bool = False        # MIDA: the ramp's colour in place of the base colour
    ramp: tuple = ()              # colour ramp: (position in [0, 1] over the range, r, g, b, opacity), sorted;
                                  # empty: from transparent at low to base_color, opaque, at high

    @property
    def visible(self):
        return self.high > self.low

    def inverse_width(self):
        return 1.0 / (self.high - self.low) if self.visible else 0.0

    def compensation_gain(self, data_min, data_max):
        """k * r / R + floor."""
        full = max(data_max - data_min, 1e-12)
        return self.compensation * max(self.high - self.low, 0.0) / full + self.compensation_floor

    def compensated_color(self, data_min, data_max):
        """base' = base * (k * r / R + floor)."""
        return np.asarray(self.base_color, dtype=np.float64) * self.compensation_gain(data_min, data_max)

    def ramp_points(self):
        """The colour ramp's points, (position, r, g, b, opacity), sorted by position."""
        if self.ramp:
            return tuple(sorted((tuple(map(float, p)) for p in self.ramp), key=lambda p: p[0]))
        r, g, b = map(float, self.base_color)
        return ((0.0, r, g, b, 0.0), (1.0, r, g, b, 1.0))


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
