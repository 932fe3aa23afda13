"""Value statistics of dense volumes."""

import numpy as np

DEFAULT_PERCENTILES = (2.0, 99.5)
_SAMPLE_TARGET = 1 << 22   # enough voxels for stable percentiles at any volume size
_BINS = 256                # histogram bins for the background peak
_BACKGROUND_SHARE = 0.2    # a peak holding at least this share of the voxels, in the low part of
                           # the range, is background (air in CT, noise around MR heads)


def background_end(sample, lo, hi):
    """The value where the histogram's background peak ends, or None when it has none. A background
    peak is the histogram's highest (smoothed) bin, in its lowest third, holding with its falling
    side at least _BACKGROUND_SHARE of the voxels and followed by the subject: its end (the first
    valley, or where the count falls below 1% of the peak) is at most half the peak, and beyond it
    the count rises again to at least twice the valley, over at least 5% of the voxels. A unimodal
    histogram (noise, or tissue alone) has none."""
    counts, edges = np.histogram(sample, bins=_BINS, range=(lo, hi))
    smooth = np.convolve(counts, np.ones(5) / 5.0, mode="same")
    peak = int(np.argmax(smooth))
    if peak >= _BINS // 3:
        return None
    end = peak
    while end + 1 < _BINS and smooth[end + 1] < smooth[end] and smooth[end + 1] > 0.01 * smooth[peak]:
        end += 1
    total = counts.sum()
    rest = smooth[end + 1:]
    if (counts[:end + 1].sum() < _BACKGROUND_SHARE * total or smooth[end] > 0.5 * smooth[peak]
            or rest.size == 0 or rest.max() < 2.0 * smooth[end] or counts[end + 1:].sum() < 0.05 * total):
        return None
    return float(edges[end + 1])


def default_range(values, percentiles=DEFAULT_PERCENTILES):
    """Visible range from the histogram: the 2nd to 99.5th percentile of the voxels (of the voxels
    above the minimum when the minimum fills more than a fifth of the grid), its low end raised past
    the histogram's background peak where it has one (air in CT, noise around an MR head), so the
    default view shows no haze box around the subject."""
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
    if hi > lo:
        end = background_end(sample, float(sample.min()), hi)
        if end is not None and lo < end < hi:
            lo = end
    if not hi > lo:
        lo, hi = float(flat.min()), float(flat.max())
        if not hi > lo:
            hi = lo + 1.0
    return lo, hi
