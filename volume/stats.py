"""Value statistics of dense volumes: the default range, and the histograms the style panel shows."""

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


# Histograms shown in the style panel (ui/histogram_images.py): a subsample is enough for a picture.
HISTOGRAM_BINS = 128
_GRADIENT_SAMPLE_TARGET = 1 << 18


def value_sample(values, target=_SAMPLE_TARGET):
    """Every k-th voxel in memory order, at most about `target` of them (float64)."""
    flat = np.ravel(values, order="K")
    return flat[::max(1, flat.size // target)].astype(np.float64)


def value_histogram(sample, low, high, bins=HISTOGRAM_BINS):
    """Counts of the sample's values in `bins` equal bins over [low, high] (values outside left out)."""
    if not high > low:
        return np.zeros(bins, np.int64)
    counts, _ = np.histogram(sample, bins=bins, range=(low, high))
    return counts


def gradient_sample(values, target=_GRADIENT_SAMPLE_TARGET):
    """(value, gradient magnitude) at a regular subset of the interior voxels, about `target` of them:
    the magnitude of central differences along the index axes, 0.5 * |v(i+1) - v(i-1)| per axis, in data
    units per voxel, as the shaders' index_gradient (the 2D transfer function's gradient axis)."""
    v = np.asarray(values)
    if v.ndim != 3 or min(v.shape) < 3:
        return np.zeros(0), np.zeros(0)
    interior = np.prod([n - 2 for n in v.shape])
    k = max(1, int(round((interior / target) ** (1.0 / 3.0))))
    centre = (slice(1, -1, k),) * 3

    def shifted(axis, offset):
        index = list(centre)
        n = v.shape[axis]
        index[axis] = slice(1 + offset, n - 1 + offset, k)
        return v[tuple(index)].astype(np.float64)

    squared = sum((0.5 * (shifted(a, 1) - shifted(a, -1))) ** 2 for a in range(3))
    return v[centre].astype(np.float64).ravel(), np.sqrt(squared).ravel()


def value_gradient_histogram(sample_values, sample_gradients, low, high, gradient_max, bins=HISTOGRAM_BINS):
    """(bins, bins) counts, [gradient row, value column]: the value over [low, high], the gradient
    magnitude as a fraction of the range's width per voxel over [0, gradient_max] (the axes of the 2D
    transfer function, modes/tf2d.py); samples outside either axis left out."""
    if not high > low or not gradient_max > 0:
        return np.zeros((bins, bins), np.int64)
    counts, _, _ = np.histogram2d(np.asarray(sample_gradients) / (high - low), sample_values, bins=bins,
                                  range=((0.0, gradient_max), (low, high)))
    return counts.astype(np.int64)


def peak_clipped(counts, quantile=0.98):
    """Counts mapped to [0, 1] linearly, 1 at the `quantile` of the bins' counts (clipped above it): one
    tall bin (a background peak at the range's edge) does not flatten the rest, and a histogram of
    similar counts keeps its shape (a log scale flattens that one)."""
    counts = np.asarray(counts, np.float64)
    top = np.quantile(counts, quantile) if counts.size else 0.0
    if top <= 0:
        top = counts.max() if counts.size else 0.0
    if top <= 0:
        return np.zeros_like(counts)
    return np.minimum(counts / top, 1.0)


def log_scaled(counts):
    """Counts mapped to [0, 1] by log(1 + n) / log(1 + max): a background peak does not flatten the rest."""
    counts = np.asarray(counts, np.float64)
    top = counts.max() if counts.size else 0.0
    if top <= 0:
        return np.zeros_like(counts)
    return np.log1p(counts) / np.log1p(top)
