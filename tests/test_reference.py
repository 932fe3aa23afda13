"""The numpy reference renderer checked against closed forms (no GPU involved)."""

import numpy as np
import pytest

from mida_paint.reference import mida
from mida_paint.reference.style import MIP_GAIN, RegionStyle


def ortho_down_k(n_i, n_j, n_k, pixels=4):
    """Orthographic camera looking along +k at an axis-aligned unit-voxel volume, one ray per voxel column."""
    # view: camera at k = -10 looking toward +k; view x = i, view y = j
    view = np.array([[1, 0, 0, -(n_i - 1) / 2],
                     [0, -1, 0, (n_j - 1) / 2],
                     [0, 0, -1, -10.0],
                     [0, 0, 0, 1]], dtype=float)
    # view has z = -(k + 10); map x in [-n_i/2, n_i/2] to NDC; near 1 (k = -9), far 100
    near, far = 1.0, 100.0
    proj = np.array([[2 / n_i, 0, 0, 0],
                     [0, 2 / n_j, 0, 0],
                     [0, 0, -2 / (far - near), -(far + near) / (far - near)],
                     [0, 0, 0, 1]])
    return view, proj, (n_i, n_j)


def slab_volume(n=8, first=2, last=5, value=1.0):
    vol = np.zeros((n, n, n))
    vol[:, :, first:last + 1] = value
    return vol


def test_pcg_hash_matches_reference_values():
    # PCG-RXS-M-XS 32 as published (Jarzynski and Olano 2020), computed by hand for v = 0 and 1
    def by_hand(v):
        state = (v * 747796405 + 2891336453) & 0xFFFFFFFF
        word = (((state >> ((state >> 28) + 4)) ^ state) * 277803737) & 0xFFFFFFFF
        return (word >> 22) ^ word
    for v in (0, 1, 12345, 2**31 + 7):
        assert int(mida.pcg_hash(v)) == by_hand(v)


def test_jitter_is_deterministic_in_unit_interval_and_changes_with_frame():
    px, py = np.meshgrid(np.arange(64), np.arange(64))
    a, b, c = mida.jitter(px, py, 3), mida.jitter(px, py, 3), mida.jitter(px, py, 4)
    assert np.array_equal(a, b)
    assert a.min() >= 0.0 and a.max() < 1.0
    assert np.mean(a != c) > 0.99
    assert 0.45 < a.mean() < 0.55


@pytest.mark.parametrize("gamma", [-1.0, -0.5, 0.0])
@pytest.mark.parametrize("sample_rate", [1.0, 2.0])
def test_constant_slab_closed_form(gamma, sample_rate):
    """A slab of constant value seen head-on: MIDA with a constant profile is plain DVR,
    A = 1 - (1 - opacity f)^thickness, C = f base' A, for every gamma <= 0 and sampling rate."""
    style = RegionStyle(low=0.75, high=1.25, base_color=(1.0, 0.5, 0.25), gamma=gamma, opacity=0.6)
    vol = slab_volume()
    view, proj, size = ortho_down_k(8, 8, 8)
    rgba, depth = mida.render_volume(vol, np.eye(4), style, (0.0, 1.0), view, proj, size,
                                     sample_rate=sample_rate)
    # samples at k = -0.5 + s / rate; those with k in (1.75, 5.25) see v = 1 (f = 0.5), beyond are invisible:
    # trilinear drops from 1 to 0 over one voxel, so v >= 0.75 holds for k in [1.75, 5.25]
    ks = -0.5 + np.arange(0, int(8 * sample_rate) + 1) / sample_rate
    vals = np.interp(ks, np.arange(8), vol[0, 0])
    inside = (vals >= 0.75) & (vals <= 1.25)
    f = (vals[inside] - 0.75) / 0.5
    a = 1 - (1 - 0.6 * f) ** (1 / sample_rate)
    colour = style.compensated_color(0.0, 1.0)
    # with a constant f every sample has the same colour; with a varying f (edges) DVR still holds
    # because MIDA's first sample scales an empty accumulator and f only rises at the front edge
    C_expected, A_expected = np.zeros(3), 0.0
    fmax = 0.0
    for fi, ai in zip(f, a):
        delta = max(fi - fmax, 0.0)
        beta = 1 - delta * (1 + gamma)
        C_expected = beta * C_expected + (1 - beta * A_expected) * ai * fi * colour
        A_expected = beta * A_expected + (1 - beta * A_expected) * ai
        fmax = max(fmax, fi)
    if sample_rate == 1.0:
        # head-on at unit steps the samples sit at voxel centres shifted by half a voxel: k = 2.5, 3.5, 4.5
        assert np.allclose(f, 0.5) and f.size == 3
        A_closed = 1 - (1 - 0.6 * 0.5) ** 3
        assert A_expected == pytest.approx(A_closed)
        assert C_expected == pytest.approx(0.5 * colour * A_closed)
    assert np.allclose(rgba[..., 3], A_expected)
    assert np.allclose(rgba[..., :3], C_expected)
    # first visible sample: the first k with v >= low, seen from the camera at k = -10
    first_k = ks[inside][0]
    assert np.allclose(depth, first_k + 10.0)


def test_step_size_correction_keeps_slab_opacity():
    """Thick constant slab: doubling the sampling rate leaves the opacity (almost) unchanged."""
    style = RegionStyle(low=0.5, high=1.5, gamma=-1.0, opacity=0.2)
    vol = np.ones((4, 4, 32))
    view, proj, size = ortho_down_k(4, 4, 32)
    a1 = mida.render_volume(vol, np.eye(4), style, (0.0, 1.0), view, proj, size, sample_rate=1.0)[0][..., 3]
    a4 = mida.render_volume(vol, np.eye(4), style, (0.0, 1.0), view, proj, size, sample_rate=4.0)[0][..., 3]
    # 33 samples of exponent 1 vs 129 samples of exponent 1/4 cover 32 voxels plus one step
    assert np.allclose(a1, 1 - 0.9 ** 33)
    assert np.allclose(a4, 1 - 0.9 ** (129 / 4))


def test_single_bright_voxel_mip_and_dvr():
    """One voxel of value 1 in zeros, ray through its centre with a sample on it."""
    vol = np.zeros((5, 5, 5))
    vol[2, 2, 2] = 1.0
    view, proj, size = ortho_down_k(5, 5, 5)
    # shift the samples onto voxel centres: sample_rate 1 starts at k = -0.5, so use rate 2 (k = -0.5, 0, 0.5, ...)
    mip = RegionStyle(low=0.0, high=1.0, base_color=(1.0, 1.0, 1.0), gamma=1.0, compensation=0.0,
                      compensation_floor=1.0)
    rgba, _ = mida.render_volume(vol, np.eye(4), mip, (0.0, 1.0), view, proj, size, sample_rate=2.0)
    centre = rgba[2, 2]
    assert centre[3] == pytest.approx(1.0)          # MIP: fmax = 1
    assert np.allclose(centre[:3], MIP_GAIN)        # the MIP end's colour: MIP_GAIN of the base colour
    assert np.allclose(rgba[0, 0], 0.0)             # rays that miss the voxel see only zeros (f = 0)
    dvr = RegionStyle(low=0.0, high=1.0, base_color=(1.0, 1.0, 1.0), gamma=-1.0, opacity=0.5,
                      compensation=0.0, compensation_floor=1.0)
    rgba, _ = mida.render_volume(vol, np.eye(4), dvr, (0.0, 1.0), view, proj, size, sample_rate=2.0)
    # samples at k = 1.5, 2.0, 2.5 see 0.5, 1.0, 0.5 (exponent 1/2)
    f = np.array([0.5, 1.0, 0.5])
    a = 1 - (1 - 0.5 * f) ** 0.5
    A = C = 0.0
    for fi, ai in zip(f, a):
        C = C + (1 - A) * ai * fi
        A = A + (1 - A) * ai
    assert rgba[2, 2, 3] == pytest.approx(A)
    assert rgba[2, 2, 0] == pytest.approx(C)


def test_mida_lets_a_later_maximum_through_where_dvr_does_not():
    """Two slabs: dim in front, bright behind. DVR hides the bright one behind an opaque front,
    MIDA modulates the front by the rise in maximum (beta = 1 - delta) and shows more of the back."""
    vol = np.zeros((4, 4, 16))
    vol[:, :, 2:7] = 0.3
    vol[:, :, 9:14] = 1.0
    view, proj, size = ortho_down_k(4, 4, 16)
    red_front = dict(low=0.1, high=1.0, opacity=1.0, compensation=0.0, compensation_floor=1.0)
    dvr = mida.render_volume(vol, np.eye(4), RegionStyle(gamma=-1.0, **red_front), (0.0, 1.0), view, proj, size)[0]
    mid = mida.render_volume(vol, np.eye(4), RegionStyle(gamma=0.0, **red_front), (0.0, 1.0), view, proj, size)[0]
    # front slab alone: f = 2/9 per sample; its colour is f; the back has f = 1
    assert mid[0, 0, 0] > dvr[0, 0, 0] + 0.2
    assert mid[0, 0, 3] == pytest.approx(1.0, abs=1e-3)


def test_empty_range_is_invisible():
    vol = np.random.default_rng(0).random((6, 6, 6))
    view, proj, size = ortho_down_k(6, 6, 6)
    rgba, depth = mida.render_volume(vol, np.eye(4), RegionStyle(low=0.5, high=0.5), (0.0, 1.0), view, proj, size)
    assert not rgba.any()
    assert np.all(depth == mida.FAR_DEPTH)


def test_brightness_compensation_formula():
    style = RegionStyle(low=100.0, high=300.0, base_color=(0.5, 1.0, 0.25), compensation=2.0, compensation_floor=0.5)
    assert np.allclose(style.compensated_color(0.0, 1000.0), np.array([0.5, 1.0, 0.25]) * (2.0 * 0.2 + 0.5))
