"""Paint-tool geometry (bpy-free) checked with numbers: unprojection, depths, surface picks, normals."""

import math

import numpy as np
import pytest

from mida_paint.paint import geometry


def look_at(eye, target, up=(0, 0, 1)):
    eye, target, up = map(np.asarray, (eye, target, up))
    f = target - eye
    f = f / np.linalg.norm(f)
    r = np.cross(f, up)
    r /= np.linalg.norm(r)
    u = np.cross(r, f)
    view = np.eye(4)
    view[0, :3], view[1, :3], view[2, :3] = r, u, -f
    view[:3, 3] = -view[:3, :3] @ eye
    return view


def perspective(fov_deg, aspect, near, far):
    f = 1 / math.tan(math.radians(fov_deg) / 2)
    return np.array([[f / aspect, 0, 0, 0], [0, f, 0, 0],
                     [0, 0, (far + near) / (near - far), 2 * far * near / (near - far)], [0, 0, -1, 0]])


def orthographic(half_w, half_h, near, far):
    return np.array([[1 / half_w, 0, 0, 0], [0, 1 / half_h, 0, 0],
                     [0, 0, -2 / (far - near), -(far + near) / (far - near)], [0, 0, 0, 1]])


def project(point, view, proj, width, height):
    c = proj @ view @ np.append(point, 1.0)
    ndc = c[:3] / c[3]
    return (ndc[0] + 1) / 2 * width, (ndc[1] + 1) / 2 * height


@pytest.mark.parametrize("proj", [perspective(40, 1.5, 0.1, 100), orthographic(3, 2, 0.1, 100)],
                         ids=["perspective", "orthographic"])
def test_mouse_on_painting_plane_lands_on_the_projected_point(proj):
    view = look_at((4, -5, 3), (0, 0, 0))
    for point in ([0.3, -0.2, 0.5], [-1.0, 0.4, -0.3]):
        px, py = project(np.array(point), view, proj, 300, 200)
        depth = geometry.view_depth(point, view)
        tip = geometry.on_painting_plane(px, py, depth, view, proj, 300, 200)
        assert np.allclose(tip, point, atol=1e-9)
    near, far = geometry.clip_depths(proj)
    assert near == pytest.approx(0.1) and far == pytest.approx(100)


def test_default_depth_is_just_in_front_of_the_box_and_clamped():
    view = look_at((0, -10, 0), (0, 0, 0))
    proj = perspective(40, 1, 0.1, 100)
    corners = [[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)]
    assert geometry.default_depth(corners, view, proj, margin=0.5) == pytest.approx(8.5)
    inside = look_at((0, -0.5, 0), (0, 0, 0))      # camera in the box: clamped to the near plane
    assert geometry.default_depth(corners, inside, proj, margin=0.5) == pytest.approx(0.1, rel=0.01)


def test_world_radius_scales_with_depth():
    view = look_at((0, -10, 0), (0, 0, 0))
    proj = perspective(90, 1, 0.1, 100)     # at depth d the half height is d
    r5 = geometry.world_radius(100, 100, 20, 5.0, view, proj, 200, 200)
    r10 = geometry.world_radius(100, 100, 20, 10.0, view, proj, 200, 200)
    assert r5 == pytest.approx(20 / 100 * 5.0) and r10 == pytest.approx(2 * r5)


def test_drag_places_an_element_every_spacing():
    path = [[0, 0, 0], [1, 0, 0], [1, 1.5, 0]]         # 2.5 long
    pts = geometry.spaced_points(path, 0.25)
    assert len(pts) == 11
    gaps = np.linalg.norm(np.diff(pts, axis=0), axis=1)
    assert np.allclose(gaps[[0, 1, 2, 5, 6]], 0.25)    # along straight parts the spacing is exact
    assert len(geometry.spaced_points([[0, 0, 0]], 0.25)) == 1


def sphere_phantom(n=48, radius=15.0, noise=0.08, seed=0):
    """Soft-edged sphere (values 1 inside, 0 outside, 1-voxel ramp) with noise."""
    i, j, k = np.meshgrid(*[np.arange(n)] * 3, indexing="ij")
    c = (n - 1) / 2
    r = np.sqrt((i - c) ** 2 + (j - c) ** 2 + (k - c) ** 2)
    vol = np.clip(radius + 0.5 - r, 0, 1)
    vol += np.random.default_rng(seed).normal(0, noise, vol.shape)
    return vol.astype(np.float64), c, radius


def test_surface_pick_on_a_noisy_sphere():
    vol, c, radius = sphere_phantom()
    index_to_world = np.diag([0.1, 0.1, 0.1, 1.0])
    rng = np.random.default_rng(1)
    for _ in range(20):
        # rays from outside toward points near the centre
        direction = rng.normal(size=3)
        direction /= np.linalg.norm(direction)
        aim = (c + rng.uniform(-5, 5, 3)) * 0.1
        origin = aim - direction * 6.0
        hit = geometry.surface_pick(vol, index_to_world, origin, direction, 20.0,
                                    geometry.range_visibility(0.5, 2.0))
        assert hit is not None
        point, t = hit
        distance_voxels = abs(np.linalg.norm(point / 0.1 - c) - radius)
        assert distance_voxels < 0.5
        normal = geometry.surface_normal(vol, index_to_world, point, lambda b: b >= 0.5)
        true = (point / 0.1 - c) / np.linalg.norm(point / 0.1 - c)
        angle = math.degrees(math.acos(np.clip(normal @ true, -1, 1)))
        assert angle < 5.0
    miss = geometry.surface_pick(vol, index_to_world, np.array([10.0, 10.0, 10.0]),
                                 np.array([1.0, 0.0, 0.0]), 20.0, geometry.range_visibility(0.5, 2.0))
    assert miss is None


def test_flat_brush_orientation_on_a_plane_phantom():
    """A tilted slab: the normal (and the flat brush's height axis) is the plane's normal,
    also at the silhouette edge of the slab where only part of the neighbourhood is inside."""
    n = 40
    i, j, k = np.meshgrid(*[np.arange(n)] * 3, indexing="ij")
    normal = np.array([0.3, -0.2, 1.0])
    normal /= np.linalg.norm(normal)
    signed = (np.stack([i, j, k], -1) - 20) @ normal
    vol = np.clip(0.5 - signed, 0, 1) + np.random.default_rng(2).normal(0, 0.05, (n, n, n))
    index_to_world = np.diag([0.5, 0.5, 0.5, 1.0])
    for aim in ([20, 20, 20], [38.5, 20, 19]):       # centre, and next to the box's side
        aim = np.array(aim, float)
        origin = (aim + normal * 15) * 0.5
        point, _ = geometry.surface_pick(vol, index_to_world, origin, -normal, 30.0,
                                         geometry.range_visibility(0.5, 2.0))
        found = geometry.surface_normal(vol, index_to_world, point, lambda b: b >= 0.5)
        assert math.degrees(math.acos(np.clip(found @ normal, -1, 1))) < 5.0
        q = geometry.rotation_to(found)
        from mida_paint.envelope import field
        z = field.quaternion_matrix(np.array(q)) @ np.array([0, 0, 1.0])
        assert np.allclose(z, found, atol=1e-9)


def test_the_registry_says_which_values_a_style_draws():
    """modes.visibility, the question every pick asks: what the style draws, not its range."""
    from mida_paint import modes
    from mida_paint.constants import LUT_SIZE
    from mida_paint.reference.style import RegionStyle
    v = np.linspace(-1.0, 3.0, 4001)
    assert (modes.visibility(RegionStyle(0.0, 2.0))(v) == ((v >= 0.0) & (v <= 2.0))).all()   # MIDA: its range
    assert not modes.visibility(RegionStyle(1.0, 1.0))(v).any()                # an empty range: carved
    assert not modes.visibility(RegionStyle(0.0, 2.0, mode="hidden"))(v).any()
    iso = RegionStyle(0.0, 0.5, mode="iso", iso_value=1.0)                     # the range plays no part
    assert (modes.visibility(iso)(v) == (v >= 1.0)).all()
    # DVR with a ramp transparent over the lower half of its range, opaque from three quarters on
    ramp = ((0.0, 1, 1, 1, 0.0), (0.5, 1, 1, 1, 0.0), (0.75, 1, 1, 1, 1.0), (1.0, 1, 1, 1, 1.0))
    drawn = modes.visibility(RegionStyle(0.0, 2.0, mode="dvr", ramp=ramp))(v)
    texel = 2.0 / (LUT_SIZE - 1)          # the interpolated texture reaches one texel further
    assert not drawn[v < 1.0 - 2 * texel].any()
    assert drawn[(v > 1.0 + texel) & (v <= 2.0)].all() and not drawn[v > 2.0 + 2 * texel].any()


def test_the_surface_pick_asks_each_region_what_it_draws():
    """region_visibility on a cone of values (10 at the centre, falling 1 a voxel): a ray along x
    meets the first sample its region's style draws; a Hidden inside region is looked through."""
    from mida_paint import modes
    from mida_paint.reference.style import RegionStyle
    n, c = 33, 16.0
    i, j, k = np.meshgrid(*[np.arange(n)] * 3, indexing="ij")
    vol = np.clip(12.0 - np.sqrt((i - c) ** 2 + (j - c) ** 2 + (k - c) ** 2), 0.0, None)
    origin, direction = np.array([-5.0, c, c]), np.array([1.0, 0.0, 0.0])

    def hit_x(outside, inside=None, inside_at=None):
        visible = geometry.region_visibility(modes.visibility(outside),
                                             modes.visibility(inside or outside), inside_at)
        hit = geometry.surface_pick(vol, np.eye(4), origin, direction, 50.0, visible)
        return None if hit is None else hit[0][0]

    assert hit_x(RegionStyle(2.0, 8.0)) == pytest.approx(c - 10.0, abs=0.01)       # value 2
    assert hit_x(RegionStyle(2.0, 8.0, mode="iso", iso_value=5.0)) == pytest.approx(c - 7.0, abs=0.01)
    assert hit_x(RegionStyle(2.0, 8.0, mode="iso", iso_value=12.5)) is None         # above every value
    assert hit_x(RegionStyle(2.0, 8.0, mode="hidden")) is None
    # the inside region (index x < 9) hides what it holds: the pick goes on to where it ends
    in_front = lambda p: p[:, 0] < 9.0                                            # noqa: E731
    assert hit_x(RegionStyle(2.0, 8.0), RegionStyle(2.0, 8.0, mode="hidden"), in_front) == pytest.approx(
        9.0, abs=0.01)
    assert hit_x(RegionStyle(2.0, 8.0), RegionStyle(2.0, 8.0), in_front) == pytest.approx(c - 10.0, abs=0.01)
