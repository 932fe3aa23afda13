"""Region growing, the envelope mask, label files and surface extraction (bpy-free numerics),
checked against closed forms and a plain flood fill."""

import collections
import math

import numpy as np
import pytest

import helpers

from mida_paint.envelope import field
from mida_paint.segmentation import envelope_mask, grow, label_io, surface

R = 12.0                                  # sphere radius in voxels
CENTRES = ((16.0, 20.0, 20.0), (40.0, 20.0, 20.0))   # 2 R apart: the spheres touch
SHAPE = (56, 40, 40)


def ramp_ball(points, centre, radius, width=1.0):
    """1 inside, 0 outside, linear over `width` across the surface (partial volume), as a CT has it."""
    d = np.linalg.norm(points - np.asarray(centre), axis=-1)
    return np.clip((radius - d) / width + 0.5, 0.0, 1.0)


def two_spheres():
    idx = np.moveaxis(np.indices(SHAPE, dtype=np.float64), 0, -1)
    values = np.maximum(ramp_ball(idx, CENTRES[0], R), ramp_ball(idx, CENTRES[1], R)) * 100.0
    return values.astype(np.float32)


def ball_envelope(centre, enclosed, matrix=np.eye(4)):
    radius = field.element_radius(enclosed, field.DEFAULT_THRESHOLD, field.DEFAULT_STIFFNESS)
    return field.make_elements(matrix, [centre], [(1.0, 0.0, 0.0, 0.0)], [radius], [field.DEFAULT_STIFFNESS],
                               [field.BALL], [(1.0, 1.0, 1.0)], [False])


def sphere_volume(r):
    return 4.0 / 3.0 * math.pi * r ** 3


@pytest.mark.parametrize("connectivity", [6, 26])
def test_the_envelope_stops_the_grow_at_the_touching_sphere(connectivity):
    values = two_spheres()
    both = grow.grow(values, CENTRES[0], 50.0, 150.0, connectivity)
    assert both.count == pytest.approx(2 * sphere_volume(R), rel=0.02)     # they touch: one region
    assert both.mask[tuple(int(c) for c in CENTRES[1])]
    # an envelope a voxel and a half larger than the first sphere
    box_lo, box_hi, inside = envelope_mask.inside_mask(ball_envelope(CENTRES[0], R + 1.5), field.DEFAULT_THRESHOLD,
                                                       np.eye(4), SHAPE)
    one = grow.grow(values, CENTRES[0], 50.0, 150.0, connectivity, inside=inside, inside_box=(box_lo, box_hi))
    assert one.count == pytest.approx(sphere_volume(R), rel=0.02)
    elements = ball_envelope(CENTRES[0], R + 1.5)       # the same, evaluating the field at candidates only
    lazily = grow.grow(values, CENTRES[0], 50.0, 150.0, connectivity,
                       inside_box=envelope_mask.reach_box(elements, np.eye(4), SHAPE),
                       restrict=lambda c, lo: envelope_mask.restrict(elements, 0.6, np.eye(4), c, lo))
    assert np.array_equal(lazily.mask, one.mask)
    idx = np.moveaxis(np.indices(SHAPE, dtype=np.float64), 0, -1)
    assert np.linalg.norm(idx[one.mask] - CENTRES[0], axis=1).max() <= R + 1.5      # none of the other sphere
    assert one.mask.sum() == one.count
    assert one.box_lo == (4, 8, 8) and one.box_hi == (29, 32, 32)   # 29: the lens of the other one


def flood_fill(candidate, seed, connectivity):
    """The plain definition: breadth-first over voxels."""
    steps = [d for d in np.ndindex(3, 3, 3) if d != (1, 1, 1)]
    steps = [tuple(x - 1 for x in d) for d in steps]
    if connectivity == 6:
        steps = [d for d in steps if sum(map(abs, d)) == 1]
    seen = np.zeros(candidate.shape, bool)
    seen[seed] = True
    queue = collections.deque([seed])
    while queue:
        p = queue.popleft()
        for d in steps:
            q = tuple(a + b for a, b in zip(p, d))
            if all(0 <= a < n for a, n in zip(q, candidate.shape)) and candidate[q] and not seen[q]:
                seen[q] = True
                queue.append(q)
    return seen


@pytest.mark.parametrize("connectivity", [6, 26])
@pytest.mark.parametrize("fill", [0.3, 0.5])
def test_grow_equals_a_flood_fill_on_random_volumes(connectivity, fill):
    rng = np.random.default_rng(int(fill * 10) + connectivity)
    values = rng.random((14, 17, 19)).astype(np.float32)
    candidate = values < fill
    for seed in map(tuple, rng.permutation(np.argwhere(candidate))[:6]):
        result = grow.grow(values, seed, 0.0, fill - 1e-7, connectivity)
        expected = flood_fill(candidate, seed, connectivity)
        assert np.array_equal(result.mask, expected)
        assert result.count == expected.sum()


def test_bad_seeds_and_ranges_are_refused_with_a_message():
    values = two_spheres()
    with pytest.raises(grow.GrowError, match="outside the range"):
        grow.grow(values, (2.0, 2.0, 2.0), 50.0, 150.0)
    with pytest.raises(grow.GrowError, match="outside the volume"):
        grow.grow(values, (-3.0, 2.0, 2.0), 50.0, 150.0)
    with pytest.raises(grow.GrowError, match="empty"):
        grow.grow(values, CENTRES[0], 150.0, 50.0)
    with pytest.raises(grow.GrowError, match="connectivity"):
        grow.grow(values, CENTRES[0], 50.0, 150.0, connectivity=18)
    box_lo, box_hi, inside = envelope_mask.inside_mask(ball_envelope(CENTRES[0], R + 1.5), field.DEFAULT_THRESHOLD,
                                                       np.eye(4), SHAPE)
    with pytest.raises(grow.GrowError, match="outside the envelope"):
        grow.grow(values, CENTRES[1], 50.0, 150.0, inside=inside, inside_box=(box_lo, box_hi))
    elements = ball_envelope(CENTRES[0], R + 1.5)
    with pytest.raises(grow.GrowError, match="outside the envelope"):
        grow.grow(values, CENTRES[1], 50.0, 150.0, inside_box=envelope_mask.reach_box(elements, np.eye(4), SHAPE),
                  restrict=lambda c, lo: envelope_mask.restrict(elements, 0.6, np.eye(4), c, lo))
    with pytest.raises(grow.GrowError, match="1024 x 1024 x 1024"):
        grow.check_size((1024, 1024, 1024))


def test_a_surface_pick_between_voxels_finds_the_visible_one():
    values = two_spheres()
    # on the sphere's surface along +k: between voxel 31 (inside, 0.5+) and 33 (outside)
    result = grow.grow(values, (16.0, 20.0, 20.0 + R + 0.4), 50.0, 150.0)
    assert result.count == pytest.approx(2 * sphere_volume(R), rel=0.02)


def test_a_progress_callback_can_cancel():
    values = two_spheres()
    calls = []

    def progress(fraction):
        calls.append(fraction)
        if fraction > 0.05:
            raise grow.Cancelled()
    with pytest.raises(grow.Cancelled):
        grow.grow(values, CENTRES[0], 50.0, 150.0, progress=progress)
    assert calls[0] == 0.0


def test_the_envelope_mask_is_the_field_at_every_voxel():
    rng = np.random.default_rng(3)
    shape = (20, 24, 18)
    index_to_world = np.array([[0.0, -1.5, 0.0, 3.0], [0.8, 0.0, 0.0, -2.0], [0.0, 0.0, 1.2, 0.5], [0, 0, 0, 1]])
    n = 5
    elements = field.make_elements(np.eye(4), rng.uniform(-15, 15, (n, 3)) * [1, 0.5, 1] + [-10, 8, 10],
                                   rng.normal(size=(n, 4)), rng.uniform(4, 9, n), rng.uniform(1, 4, n),
                                   [field.BALL, field.CAPSULE, field.ELLIPSOID, field.CUBE, field.BALL],
                                   rng.uniform(0.5, 2, (n, 3)), [False, False, False, False, True])
    result = envelope_mask.inside_mask(elements, 0.6, index_to_world, shape)
    idx = np.moveaxis(np.indices(shape, dtype=np.float64), 0, -1).reshape(-1, 3)
    world = idx @ index_to_world[:3, :3].T + index_to_world[:3, 3]
    expected = (field.field(elements, world) > 0.6).reshape(shape)
    assert expected.sum() > 100
    full = np.zeros(shape, bool)
    box_lo, box_hi, inside = result
    full[tuple(slice(a, b + 1) for a, b in zip(box_lo, box_hi))] = inside
    assert np.array_equal(full, expected)
    assert envelope_mask.inside_mask(field.Elements.empty(), 0.6, index_to_world, shape) is None
    # at candidate voxels only (a grow's value range), over the box the positive elements reach
    assert envelope_mask.reach_box(elements, index_to_world, shape) == (box_lo, box_hi)
    candidate = rng.random(inside.shape) < 0.5
    restricted = envelope_mask.restrict(elements, 0.6, index_to_world, candidate.copy(), np.array(box_lo))
    assert np.array_equal(restricted, candidate & inside)


def rotated_anisotropic():
    """index -> object: spacing 0.8, 1.1, 1.4, rotated 30 degrees about (1, 2, 3), offset."""
    axis = np.array([1.0, 2.0, 3.0]) / np.linalg.norm([1.0, 2.0, 3.0])
    angle = math.radians(30.0)
    k = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    rotation = np.eye(3) + math.sin(angle) * k + (1 - math.cos(angle)) * k @ k
    m = np.eye(4)
    m[:3, :3] = rotation @ np.diag([0.8, 1.1, 1.4])
    m[:3, 3] = (5.0, -7.0, 2.0)
    return m


def ball_in_world(shape, index_to_object, centre_index, radius):
    idx = np.moveaxis(np.indices(shape, dtype=np.float64), 0, -1)
    world = idx @ index_to_object[:3, :3].T + index_to_object[:3, 3]
    centre = index_to_object[:3, :3] @ centre_index + index_to_object[:3, 3]
    return (ramp_ball(world, centre, radius, width=1.4) * 100.0).astype(np.float32), centre


def test_the_data_surface_of_a_sphere_has_its_area_volume_and_place():
    openvdb = helpers.openvdb()
    shape = (34, 26, 22)
    m = rotated_anisotropic()
    radius = 10.0                                          # world units: 12.5, 9.1 and 7.1 voxels
    values, centre = ball_in_world(shape, m, np.array([16.0, 12.5, 10.5]), radius)
    result = grow.grow(values, (16.0, 12.5, 10.5), 50.0, 150.0)
    vertices, triangles = surface.extract(openvdb, result.mask, result.box_lo, result.box_hi, m, values, 50.0)
    assert surface.area(vertices, triangles) == pytest.approx(4 * math.pi * radius ** 2, rel=0.02)
    assert surface.enclosed_volume(vertices, triangles) == pytest.approx(sphere_volume(radius), rel=0.02)
    distances = np.linalg.norm(vertices - centre, axis=1)
    assert np.abs(distances - radius).max() < 0.3            # a sphere at the right place
    smoothed = surface.taubin_smooth(vertices, triangles, 10)
    assert surface.enclosed_volume(smoothed, triangles) == pytest.approx(sphere_volume(radius), rel=0.02)


def test_the_mask_surface_smoothed_keeps_the_volume():
    openvdb = helpers.openvdb()
    values = two_spheres()
    result = grow.grow(values, CENTRES[0], 50.0, 150.0, inside=np.arange(SHAPE[0])[:, None, None] < 28,
                       inside_box=((0, 0, 0), (SHAPE[0] - 1, SHAPE[1] - 1, SHAPE[2] - 1)))
    vertices, triangles = surface.extract(openvdb, result.mask, result.box_lo, result.box_hi, np.eye(4),
                                          source="MASK")
    raw = surface.area(vertices, triangles)
    smooth = surface.taubin_smooth(vertices, triangles, 20)
    # the voxel steps overestimate the area; Taubin's filter removes most of that, not the volume
    assert surface.area(smooth, triangles) < raw
    assert surface.area(smooth, triangles) == pytest.approx(4 * math.pi * R ** 2, rel=0.05)
    assert surface.enclosed_volume(smooth, triangles) == pytest.approx(result.count, rel=0.03)


def test_the_cut_between_touching_spheres_is_closed():
    openvdb = helpers.openvdb()
    values = two_spheres()
    box_lo, box_hi, inside = envelope_mask.inside_mask(ball_envelope(CENTRES[0], R + 1.5), field.DEFAULT_THRESHOLD,
                                                       np.eye(4), SHAPE)
    one = grow.grow(values, CENTRES[0], 50.0, 150.0, inside=inside, inside_box=(box_lo, box_hi))
    vertices, triangles = surface.extract(openvdb, one.mask, one.box_lo, one.box_hi, np.eye(4), values, 50.0)
    edges = np.sort(np.concatenate([triangles[:, [0, 1]], triangles[:, [1, 2]], triangles[:, [2, 0]]]), axis=1)
    _, uses = np.unique(edges, axis=0, return_counts=True)
    assert np.all(uses == 2)                                  # watertight: every edge has two faces
    assert surface.enclosed_volume(vertices, triangles) == pytest.approx(sphere_volume(R), rel=0.02)
    assert vertices[:, 0].max() <= CENTRES[0][0] + R + 1.5     # the envelope ends it


def test_label_files_round_trip_next_to_the_scan(tmp_path):
    openvdb = helpers.openvdb()
    values = two_spheres()
    m = rotated_anisotropic()
    scan = tmp_path / "head.vdb"
    helpers.write_vdb(scan, values)
    result = grow.grow(values, CENTRES[0], 50.0, 150.0)
    path = label_io.label_path(str(scan), "Left ball/1")
    assert path == str(tmp_path / "head_label_Left_ball_1.vdb")
    written = label_io.write_label(openvdb, path, result.mask, result.box_lo, result.box_hi, m, {"mida_label": "x"})
    again = label_io.write_label(openvdb, path, result.mask, result.box_lo, result.box_hi, m)
    assert written == path and again != path                 # never over another file
    back = label_io.read_label(openvdb, written, SHAPE, m)
    assert np.array_equal(back, result.mask)
    shifted = m.copy()
    shifted[:3, 3] += m[:3, :3] @ (0.5, 0.0, 0.0)
    from mida_paint.volume import vdb
    with pytest.raises(vdb.VolumeLoadError, match="line up"):
        label_io.read_label(openvdb, written, SHAPE, shifted)
