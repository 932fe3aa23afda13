"""Sample accumulation and the progressive viewport's decisions, free of bpy and GPU calls.

A frame's jitter grain (one jittered ray start per pixel) averages out over jittered frames
drawn with different sample indices (FrameView.sample; the jitter hash takes it). Final renders
average render_samples of them per band; the Rendered viewport keeps averaging while nothing
changes, up to viewport_samples. Both use SampleMean, so a viewport that finished refining shows
what a final render with as many samples shows.
"""

import numpy as np


class SampleMean:
    """The running mean of premultiplied RGBA frames (colour and alpha averaged alike, so the
    mean is itself premultiplied); the depth is the first sample's: the one-sample frame's depth,
    exactly, whatever the sample count (an average would mix the far depth of a ray that missed
    with the near one of a ray that hit)."""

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
        # the incremental mean: mean_n = mean_(n-1) + (x_n - mean_(n-1)) / n, in place
        self.color += (color - self.color) / np.float32(self.count)
        return self.color


def mean_of_samples(draw_sample, samples):
    """(mean colour, first depth) of draw_sample(index) -> (color, depth) over sample indices
    0 .. samples - 1."""
    mean = SampleMean()
    for index in range(max(1, int(samples))):
        color, depth = draw_sample(index)
        mean.add(color, depth)
    return mean.color, mean.depth


class ViewportAccumulation:
    """What the Rendered viewport draws next while it refines, and the running mean it shows.

    A frame is identified by its key (view and projection matrices, region size: what the
    viewport passes); invalidate() is view_update's (any depsgraph change). A new key or an
    invalidation starts again from sample 0; otherwise each redraw adds the next jittered sample
    until target samples are averaged (target 0: refine without end). view_draw asks
    next_sample(), draws that sample, add()s it, shows the mean and tags a redraw while
    wants_more().
    """

    def __init__(self):
        self.mean = SampleMean()
        self.key = None

    def invalidate(self):
        self.key = None
        self.mean.reset()

    def next_sample(self, key, target):
        """The sample index to draw for this key, or None when the mean already has target samples."""
        if key != self.key:
            self.key = key
            self.mean.reset()
        if target > 0 and self.mean.count >= target:
            return None
        return self.mean.count

    def add(self, color):
        """Fold in the drawn sample; returns the mean to show."""
        return self.mean.add(color)

    def wants_more(self, target):
        return target <= 0 or self.mean.count < target
