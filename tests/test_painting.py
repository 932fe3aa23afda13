"""Paint-tool geometry (bpy-free) checked with numbers: unprojection, depths, surface picks, normals."""

import math

import numpy as np
import pytest

from mida_paint.envelope import painting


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
        depth = painting.view_depth(point, view)
        tip = painting.on_painting_plane(px, py, depth, view, proj, 300, 200)
        assert np.allclose(tip, point, atol=1e-9)
    near, far = painting.clip_depths(proj)
    assert near == pytest.approx(0.1) and far == pytest.approx(100)


def test_default_depth_is_just_in_front_of_the_box_and_clamped():
    view = look_at((0, -10, 0), (0, 0, 0))
    proj = perspective(40, 1, 0.1, 100)
    corners = [[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)]
    assert painting.default_depth(corners, view, proj, margin=0.5) == pytest.approx(8.5)
    inside = look_at((0, -0.5, 0), (0, 0, 0))      # camera in the box: clamped to the near plane
    assert painting.default_depth(corners, inside, proj, margin=0.5) == pytest.approx(0.1, rel=0.01)


def test_world_radius_scales_with_depth():
    view = look_at((0, -10, 0), (0, 0, 0))
    proj = perspective(90, 1, 0.1, 100)     # at depth d the half height is d
    r5 = painting.world_radius(100, 100, 20, 5.0, view, proj, 200, 200)
    r10 = painting.world_radius(100, 100, 20, 10.0, view, proj, 200, 200)
    assert r5 == pytest.approx(20 / 100 * 5.0) and r10 == pytest.approx(2 * r5)


def test_drag_places_an_element_every_spacing():
    path = [[0, 0, 0], [1, 0, 0], [1, 1.5, 0]]         # 2.5 long
    pts = painting.spaced_points(path, 0.25)
    assert len(pts) == 11
    gaps = np.linalg.norm(np.diff(pts, axis=0), axis=1)
    assert np.allclose(gaps[[0, 1, 2, 5, 6]], 0.25)    # along straight parts the spacing is exact
    assert len(painting.spaced_points([[0, 0, 0]], 0.25)) == 1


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
        hit = painting.surface_pick(vol, index_to_world, origin, direction, 20.0,
                                    painting.range_visibility(0.5, 2.0))
        assert hit is not None
        point, t = hit
        distance_voxels = abs(np.linalg.norm(point / 0.1 - c) - radius)
        assert distance_voxels < 0.5
        normal = painting.surface_normal(vol, index_to_world, point, lambda b: b >= 0.5)
        true = (point / 0.1 - c) / np.linalg.norm(point / 0.1 - c)
        angle = math.degrees(math.acos(np.clip(normal @ true, -1, 1)))
        assert angle < 5.0
    miss = painting.surface_pick(vol, index_to_world, np.array([10.0, 10.0, 10.0]),
                                 np.array([1.0, 0.0, 0.0]), 20.0, painting.range_visibility(0.5, 2.0))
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
        point, _ = painting.surface_pick(vol, index_to_world, origin, -normal, 30.0,
                                         painting.range_visibility(0.5, 2.0))
        found = painting.surface_normal(vol, index_to_world, point, lambda b: b >= 0.5)
        assert math.degrees(math.acos(np.clip(found @ normal, -1, 1))) < 5.0
        q = painting.rotation_to(found)
        from mida_paint.envelope import field
        z = field.quaternion_matrix(np.array(q)) @ np.array([0, 0, 1.0])
        assert np.allclose(z, found, atol=1e-9)
