"""Region styles and the per-style constants that the shader and the reference share."""

from dataclasses import dataclass

import numpy as np

# Brightness compensation defaults (DESIGN.md, thesis eq. 3.4):
# base' = base * (k * r / R + floor). Chosen by looking at CT and MR renders:
# with k = 1 and floor = 1 a window of a tenth of the data range keeps its
# base colour (x1.1) and the full range is lifted to x2, which evens out the
# dimming that wide MIDA ranges show.
DEFAULT_COMPENSATION = 1.0
DEFAULT_FLOOR = 1.0

# Early ray termination threshold: once the running maximum reached the top
# of the range no later sample can lower beta, and with A >= this value the
# rest of the ray can add at most 1 - A < half a display step (1/512).
OPAQUE_ENOUGH = 1.0 - 1.0 / 1024.0


@dataclass
class RegionStyle:
    low: float = 0.0
    high: float = 1.0
    base_color: tuple = (1.0, 1.0, 1.0)
    gamma: float = 0.0            # -1 DVR, 0 MIDA, +1 MIP
    opacity: float = 1.0          # opacity scale
    compensation: float = DEFAULT_COMPENSATION
    compensation_floor: float = DEFAULT_FLOOR

    @property
    def visible(self):
        return self.high > self.low

    def inverse_width(self):
        return 1.0 / (self.high - self.low) if self.visible else 0.0

    def compensated_color(self, data_min, data_max):
        """base' = base * (k * r / R + floor)."""
        full = max(data_max - data_min, 1e-12)
        gain = self.compensation * max(self.high - self.low, 0.0) / full + self.compensation_floor
        return np.asarray(self.base_color, dtype=np.float64) * gain
