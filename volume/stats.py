"""Value statistics of dense volumes."""

import numpy as np

DEFAULT_PERCENTILES = (2.0, 99.5)
_SAMPLE_TARGET = 1 << 22   # enough voxels for stable percentiles at any volume size


def default_range(values, percentiles=DEFAULT_PERCENTILES):
    """Visible range from the histogram: the 2nd to 99.5th percentile of the voxels
    (of the voxels above the minimum when the minimum fills more than a fifth of the grid)."""
    flat = np.ravel(values, order="K")     # memory order: a view for any reader's layout, not a copy
    stride = max(1, flat.size // _SAMPLE_TARGET)
    sample = flat[::stride]
    # Padding or masked-out background (one value over much of the grid, as in
    # skull-stripped MR templates) would set the low end; leave it out.
    floor = sample.min()
    if (sample == floor).mean() > 0.2 and (sample > floor).sum() >= 0.05 * sample.size:
        sample = sample[sample > floor]
    lo, hi = np.percentile(sample, percentiles)
    lo, hi = float(lo), float(hi)
    if not hi > lo:
        lo, hi = float(flat.min()), float(flat.max())
        if not hi > lo:
            hi = lo + 1.0
    return lo, hi
