"""Sample accumulation and the progressive viewport's decisions, free of bpy and GPU calls.

A frame's jitter grain (one jittered ray start per pixel) averages out over jittered frames
drawn with different sample indices (FrameView.sample; the jitter hash and the path tracer's
streams take it). Final renders average render_samples of them per band; the Rendered viewport
keeps averaging while nothing changes, up to viewport_samples. Both average on the GPU through
FrameRenderer.accumulate / add_sample (gpu_shaders/accumulate.frag), so a viewport that finished
refining shows what a final render with as many samples shows; SampleMean is that running mean's
numpy twin, which the tests hold the GPU's against.
"""

import numpy as np


class SampleMean:
    """The running mean of premultiplied RGBA frames (colour and alpha averaged alike, so the
    mean is itself premultiplied); the depth is the first sample's: the one-sample frame's depth,
    exactly, whatever the sample count (an average would mix the far depth of a ray that missed
    with the near one of a ray that hit). accumulate.frag does the same arithmetic in the same order."""

    def __init__(self):
        self.reset()

    def reset(self):
        self.count = 0
        self.color = None
        self.depth = None

    def add(self, color, depth=None):
        """Fold in one more sample's (h, w, 4) colour and (h, w[, 1]) depth; returns the mean colour."""
        color = np.asarray(color, dtype=np.float32)
        if self.count == 0 or self.color is None or self.color.shape != color.shape:
            self.count = 1
            self.color = color.copy()
            self.depth = None if depth is None else np.array(depth, dtype=np.float32)
            return self.color
        self.count += 1
        # the incremental mean: mean_n = mean_(n-1) + (x_n - mean_(n-1)) / n, in place (one temporary)
        step = np.subtract(color, self.color)
        np.divide(step, np.float32(self.count), out=step)
        self.color += step
        return self.color


class ViewportAccumulation:
    """What the Rendered viewport draws next while it refines: the count of samples in the running
    mean it shows (the mean itself is on the GPU, FrameRenderer.add_sample).

    A frame is identified by its key (view and projection matrices, region size: what the
    viewport passes); invalidate() is view_update's (any depsgraph change). A new key or an
    invalidation starts again from sample 0; otherwise each redraw adds the next jittered sample
    until target samples are averaged (target 0: refine without end). view_draw asks
    next_sample(), draws that sample, folds it in (add_sample with that index), add()s it here,
    shows the mean and tags a redraw while wants_more().
    """

    def __init__(self):
        self.count = 0
        self.key = None

    def invalidate(self):
        self.key = None
        self.count = 0

    def is_new(self, key):
        """Whether a frame with this key would start again (the view or the data changed)."""
        return key != self.key

    def next_sample(self, key, target):
        """The sample index to draw for this key, or None when the mean already has target samples."""
        if key != self.key:
            self.key = key
            self.count = 0
        if target > 0 and self.count >= target:
            return None
        return self.count

    def add(self):
        """Count the sample drawn and folded in; returns the samples in the mean."""
        self.count += 1
        return self.count

    def wants_more(self, target):
        return target <= 0 or self.count < target


NAVIGATION_DIVISORS = (1, 2, 3, 4)     # navigation frames: 1/d of the pixels per axis


class NavigationResolution:
    """The resolution of the viewport's frames while the view or the data change: the least
    reduction whose measured frame time holds the target frame rate.

    record() keeps the recent times of frames drawn at each divisor; a divisor never drawn is
    estimated from the nearest one drawn, the time scaling with the pixel count (1 / d^2: an
    under-estimate where a frame has fixed costs, corrected once that divisor has been drawn and
    measured). With no measurement yet, frames are drawn at full resolution (and measured).
    """

    def __init__(self, history=4):
        self.history = history
        self.times = {}              # divisor -> recent frame seconds

    def record(self, seconds, divisor):
        recent = self.times.setdefault(divisor, [])
        recent.append(float(seconds))
        del recent[:-self.history]

    def estimate(self, divisor):
        """Expected seconds of a frame at this divisor, or None before any frame was measured."""
        if divisor in self.times:
            return float(np.median(self.times[divisor]))
        if not self.times:
            return None
        nearest = min(self.times, key=lambda d: abs(d - divisor))
        return float(np.median(self.times[nearest])) * (nearest / divisor) ** 2

    def divisor(self, target_fps):
        """The smallest divisor expected to hold target_fps (the largest when none does)."""
        budget = 1.0 / max(float(target_fps), 1e-3)
        for divisor in NAVIGATION_DIVISORS:
            expected = self.estimate(divisor)
            if expected is None or expected <= budget:
                return divisor
        return NAVIGATION_DIVISORS[-1]


def reduced_size(size, divisor):
    """The pixel size of a navigation frame of a (width, height) region."""
    return max(1, -(-size[0] // divisor)), max(1, -(-size[1] // divisor))
