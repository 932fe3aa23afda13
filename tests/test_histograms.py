"""The style panel's histograms: the bpy-free numbers (volume/stats.py) against closed forms, the pixels
(ui/histogram_images.py) against what they encode, and the panel drawing them without error."""

import numpy as np
import pytest

from mida_paint.volume import stats
from mida_paint.ui import histogram_images

from helpers import add_volume, write_vdb

A, B = 10.0, 30.0


def step_volume(n=16):
    """A below x index n/2, B from there on: one plane pair with gradient 0.5 (B - A), zero elsewhere."""
    values = np.full((n, n, n), A, np.float32)
    values[n // 2:] = B
    return values


def test_value_histogram_counts_the_two_values():
    values = step_volume()
    counts = stats.value_histogram(stats.value_sample(values), 0.0, 40.0, bins=4)
    half = values.size // 2
    assert counts.tolist() == [0, half, 0, half]
    # outside the range: left out; an empty range: no counts
    assert stats.value_histogram(stats.value_sample(values), 11.0, 29.0, bins=4).sum() == 0
    assert stats.value_histogram(stats.value_sample(values), 5.0, 5.0, bins=4).tolist() == [0, 0, 0, 0]


def test_value_sample_subsamples_large_volumes():
    values = np.arange(1000, dtype=np.float32)
    assert stats.value_sample(values, target=100).tolist() == list(range(0, 1000, 10))


@pytest.mark.parametrize("target", [1 << 18, 100])
def test_gradient_of_a_linear_volume_is_its_slope(target):
    """v = 3 i + 4 j: central differences give |grad v| = 5 at every interior voxel, at any stride."""
    n = 20
    i, j, k = np.meshgrid(*(np.arange(n),) * 3, indexing="ij")
    values = (3.0 * i + 4.0 * j + 0.0 * k).astype(np.float32)
    sample_values, magnitudes = stats.gradient_sample(values, target=target)
    assert magnitudes.size == sample_values.size > 0
    np.testing.assert_allclose(magnitudes, 5.0, rtol=1e-12)
    stride = max(1, int(round(((n - 2) ** 3 / target) ** (1 / 3))))
    centres = np.arange(1, n - 1, stride)
    assert sample_values.size == centres.size ** 3
    expected = (3.0 * centres[:, None, None] + 4.0 * centres[None, :, None] + 0 * centres[None, None, :]).ravel()
    np.testing.assert_array_equal(sample_values, expected)


def test_value_gradient_histogram_of_a_step():
    """Interior voxels of the step volume: away from the step gradient 0 at A or B; on the two planes
    beside it gradient 0.5 (B - A), i.e. half the range [A, B] a voxel, at A (left) and B (right)."""
    n, bins = 16, 8
    values, magnitudes = stats.gradient_sample(step_volume(n))
    counts = stats.value_gradient_histogram(values, magnitudes, A, B, gradient_max=1.0, bins=bins)
    plane = (n - 2) ** 2
    expected = np.zeros((bins, bins), np.int64)
    expected[0, 0] = expected[0, -1] = (n // 2 - 2) * plane     # flat, on either side
    expected[bins // 2, 0] = expected[bins // 2, -1] = plane     # the planes beside the step
    np.testing.assert_array_equal(counts, expected)
    # a gradient axis that stops below 0.5 leaves the step's planes out
    low_axis = stats.value_gradient_histogram(values, magnitudes, A, B, gradient_max=0.4, bins=bins)
    assert low_axis.sum() == 2 * (n // 2 - 2) * plane


def test_log_scaled():
    counts = np.array([0, 1, 9, 99])
    np.testing.assert_allclose(stats.log_scaled(counts), np.log1p(counts) / np.log(100.0))
    assert stats.log_scaled(np.zeros(5)).tolist() == [0.0] * 5


def test_peak_clipped():
    """Linear, 1 at the 98th percentile of the bins: of 100 bins, 1 tall bin and 99 of count 10, all
    but the tall one reach 1 (instead of 10/1000)."""
    counts = np.array([1000] + [10] * 98 + [5])
    scaled = stats.peak_clipped(counts)
    np.testing.assert_allclose(scaled, [1.0] + [1.0] * 98 + [0.5])
    np.testing.assert_allclose(stats.peak_clipped([0, 2, 4]), [0.0, 2 / 3.92, 1.0])
    assert stats.peak_clipped(np.zeros(4)).tolist() == [0.0] * 4


def test_value_histogram_pixels_are_bars_of_the_counts():
    height = 10
    counts = np.array([0, 1, 4] + [4] * 97)
    pixels = histogram_images.value_histogram_pixels(counts, height)
    assert pixels.shape == (height, 100, 4) and pixels.dtype == np.float32
    bar = np.array(histogram_images._BAR, np.float32)
    tall = (pixels == bar).all(-1).sum(axis=0)
    assert tall[:3].tolist() == [0, int(np.ceil(height / 4)), height] and (tall[3:] == height).all()
    # bars stand on row 0 (Blender's bottom row)
    assert (pixels[0, 1] == bar).all() and not (pixels[-1, 1] == bar).all()


def test_value_gradient_pixels_lay_the_rectangles_over_the_counts():
    from mida_paint.modes import tf2d
    counts = np.zeros((8, 8))
    counts[0, 0] = 100
    plain = histogram_images.value_gradient_pixels(counts)
    background = histogram_images._BACKGROUND[0]
    assert np.allclose(plain[0, 0, :3], 1.0) and np.allclose(plain[1:, 1:, :3], background)
    # a red rectangle over every value and gradient, opaque: 0.7 red over the grey
    table = tf2d.bake([(0.0, 1.0, 0.0, 10.0, 1.0, 0.0, 0.0, 1.0)], 0.0, 1.0)
    red = histogram_images.value_gradient_pixels(counts, table)
    w = histogram_images._RECTANGLE_WEIGHT
    np.testing.assert_allclose(red[..., :3], (1 - w) * plain[..., :3] + w * np.array([1.0, 0.0, 0.0]), atol=1e-6)


class Layout:
    """Records what the histogram drawing puts on a panel."""

    def __init__(self, log):
        self.log = log
        self.scale_y = 1.0

    def column(self, **kw):
        return Layout(self.log)

    box = row = column

    def label(self, text="", **kw):
        self.log.append(("label", text))

    def prop(self, data, name, **kw):
        self.log.append(("prop", name))

    def template_color_ramp(self, data, name, **kw):
        self.log.append(("ramp", name))

    def template_icon(self, icon_value=0, scale=1.0):
        self.log.append(("icon", icon_value, scale, self.scale_y))


def test_panel_draws_the_histograms_of_the_loaded_volume(empty_scene, tmp_path):
    from mida_paint.engine import volume_cache
    from mida_paint.modes import ramp
    values = step_volume(16)
    path = tmp_path / "step.vdb"
    write_vdb(path, values)
    obj = add_volume(path, low=0.0, high=40.0)
    style = obj.data.mida.outside
    style.set_ramp([(0.0, 0.0, 0.0, 0.0, 0.0), (1.0, 1.0, 1.0, 1.0, 1.0)])
    # not loaded yet: a note, no icon, nothing loaded by the panel
    log = []
    ramp.draw(Layout(log), style)
    assert ("ramp", "color_ramp") in log and not [e for e in log if e[0] == "icon"]
    assert any(e[0] == "label" and "Histogram" in e[1] for e in log)
    key = volume_cache.cache_key(str(path), obj.data.mida.grid_name)
    assert key not in volume_cache.cached_keys()

    volume_cache.get(str(path), obj.data.mida.grid_name)
    log = []
    ramp.draw(Layout(log), style)
    icons = [e for e in log if e[0] == "icon"]
    # (the icon id is 0 without a window manager, as headless here; the preview's pixels are checked)
    assert len(icons) == 1
    assert icons[0][3] == pytest.approx(histogram_images.STRIP_HEIGHT / stats.HISTOGRAM_BINS)
    assert log.index(icons[0]) < log.index(("ramp", "color_ramp"))       # above the ramp widget
    preview = histogram_images._previews[f"{obj.data.name_full}|mida.outside|values"]
    expected = histogram_images.value_histogram_pixels(
        stats.value_histogram(values.ravel().astype(np.float64), 0.0, 40.0))
    assert tuple(preview.image_size) == (expected.shape[1], expected.shape[0])
    pixels = np.empty(expected.size, np.float32)
    preview.image_pixels_float.foreach_get(pixels)
    # (a preview stores 8 bits a channel)
    np.testing.assert_allclose(pixels.reshape(expected.shape), expected, atol=0.6 / 255)

    # a new range remakes the picture; the same range reuses it
    style.range_high = 20.0
    ramp.draw(Layout([]), style)
    preview.image_pixels_float.foreach_get(pixels)
    assert not np.allclose(pixels.reshape(expected.shape), expected)

    # the 2D histogram under the rectangles, through the panel's style drawing
    from mida_paint.operators.volume_ops import add_tf_rectangle
    from mida_paint.ui import panels
    style.mode = "dvr2d"
    add_tf_rectangle(style)
    log = []
    panels_layout = PermissiveLayout(log)
    panels._draw_style(panels_layout, style)
    icons = [e for e in log if e[0] == "template_icon"]
    assert len(icons) == 1 and icons[0][2]["scale"] == histogram_images.STRIP_SCALE
    assert f"{obj.data.name_full}|mida.outside|gradients" in histogram_images._previews


class PermissiveLayout:
    """Any layout call works and is recorded (the panel's full style drawing)."""

    def __init__(self, log):
        self._log = log

    def __getattr__(self, name):
        def call(*args, **kw):
            self._log.append((name, args, kw))
            return PermissiveLayout(self._log)
        return call

    def __setattr__(self, name, value):
        object.__setattr__(self, name, value)
