"""bpy-free geometry of the Envelope Brush: mouse rays, the painting plane, surface picking,
surface normals, brush sizes, stroke spacing and the range eyedropper's range (thesis 3.3.2,
3.3.7); the brush's defaults.

Views are given as numpy 4x4 `view` (world -> view) and `proj` (view -> clip) matrices and
a region size; pixel coordinates are Blender's region coordinates (origin bottom left).
"""

import numpy as np

from ..volume.sampling import box_interval, trilinear

FLAT_HEIGHT = 0.3      # the flat brush's thickness, a fraction of its radius (default)
SPACING = 0.25         # distance between the elements of a drag, a fraction of the radius (default)


def mouse_ray(px, py, view, proj, width, height):
    """World origin (on the near plane), unit direction and far-plane distance of a region pixel."""
    ndc = np.array([px / width * 2 - 1, py / height * 2 - 1])
    inv = np.linalg.inv(np.asarray(proj) @ np.asarray(view))

    def unproject(z):
        p = inv @ np.array([ndc[0], ndc[1], z, 1.0])
        return p[:3] / p[3]

    near, far = unproject(-1.0), unproject(1.0)
    seg = far - near
    length = float(np.linalg.norm(seg))
    return near, seg / length, length


def view_depth(point, view):
    """Distance in front of the camera along its view axis (positive in front)."""
    return float(-(np.asarray(view)[2, :3] @ np.asarray(point) + np.asarray(view)[2, 3]))


def clip_depths(proj):
    """Near and far view depths of a projection matrix (perspective or orthographic)."""
    p = np.asarray(proj)
    if abs(p[3, 3]) > 0.5:          # orthographic
        near = (p[2, 3] + 1) / p[2, 2]
        far = (p[2, 3] - 1) / p[2, 2]
    else:
        near = p[2, 3] / (p[2, 2] - 1)
        far = p[2, 3] / (p[2, 2] + 1)
    return float(near), float(far)


def on_painting_plane(px, py, depth, view, proj, width, height):
    """Where the mouse ray meets the plane parallel to the screen at view depth `depth`."""
    origin, direction, _ = mouse_ray(px, py, view, proj, width, height)
    axis = -np.asarray(view)[2, :3]                 # camera forward in world space
    d0 = view_depth(origin, view)
    t = (depth - d0) / float(direction @ axis)
    return origin + t * direction


def default_depth(box_corners, view, proj, margin):
    """Brush depth just in front of the volume's box: the nearest corner's depth minus margin,
    clamped between the near and far planes."""
    near, far = clip_depths(proj)
    nearest = min(view_depth(c, view) for c in box_corners)
    return float(np.clip(nearest - margin, near * 1.001 + 1e-9, far * 0.999))


def world_radius(px, py, radius_px, depth, view, proj, width, height):
    """World radius that a radius of radius_px pixels covers at view depth `depth`."""
    a = on_painting_plane(px, py, depth, view, proj, width, height)
    b = on_painting_plane(px + radius_px, py, depth, view, proj, width, height)
    return float(np.linalg.norm(b - a))


def pixel_radius(px, py, radius, depth, view, proj, width, height):
    """Pixels that a world radius covers at view depth `depth` (inverse of world_radius: the
    screen-parallel plane is an affine image of the region, so the ratio is constant)."""
    return float(radius) / world_radius(px, py, 1.0, depth, view, proj, width, height)


def spaced_points(path, spacing):
    """Points every `spacing` along a polyline (its first point included): one stroke element each."""
    path = np.asarray(path, dtype=np.float64).reshape(-1, 3)
    if len(path) == 0:
        return path
    out = [path[0]]
    carry = 0.0                      # distance travelled since the last placed point
    for a, b in zip(path[:-1], path[1:]):
        seg = float(np.linalg.norm(b - a))
        if seg == 0.0:
            continue
        pos = spacing - carry
        while pos <= seg + 1e-6 * spacing:      # round-off must not drop the path's last point
            out.append(a + (b - a) * (pos / seg))
            pos += spacing
        carry = seg - (pos - spacing)
    return np.array(out)


def surface_pick(values, index_to_world, origin, direction, length, visible, step_voxels=0.5,
                 bisection_steps=8):
    """First point along a world ray where `visible(values, index_positions) -> bool array`
    holds, refined to sub-voxel precision by bisection; None if the ray sees nothing.

    Returns (world point, ray parameter t)."""
    world_to_index = np.linalg.inv(np.asarray(index_to_world))
    o_i = world_to_index[:3, :3] @ origin + world_to_index[:3, 3]
    d_i = world_to_index[:3, :3] @ direction
    n = np.array(values.shape, np.float64)
    t0, t1 = box_interval(o_i[None], d_i[None], -0.5, n - 0.5)
    t0, t1 = max(float(t0[0]), 0.0), min(float(t1[0]), length)
    if not t0 < t1:
        return None
    step = step_voxels / float(np.linalg.norm(d_i))      # world t per half voxel
    ts = np.arange(t0, t1 + step, step)
    ts[-1] = min(ts[-1], t1)
    hits = np.flatnonzero(visible(values, o_i + ts[:, None] * d_i))
    if hits.size == 0:
        return None
    k = int(hits[0])
    if k == 0:
        t_hit = ts[0]
    else:
        lo, hi = ts[k - 1], ts[k]
        for _ in range(bisection_steps):
            mid = 0.5 * (lo + hi)
            if visible(values, (o_i + mid * d_i)[None])[0]:
                hi = mid
            else:
                lo = mid
        t_hit = hi
    return origin + t_hit * direction, float(t_hit)


def range_visibility(low, high):
    """visible(values, p) for a single style's range (the outside style, without an envelope)."""
    def visible(values, p):
        v = trilinear(values, p)
        return (v >= low) & (v <= high) & (high > low)
    return visible


def region_visibility(outside_drawn, inside_drawn, inside_at=None):
    """visible(values, p) for surface_pick: the value sampled at each index position, asked of the
    style of the region it lies in. outside_drawn, inside_drawn: data values -> bool array, what each
    style draws (modes.visibility); inside_at: index positions -> bool array, True in the inside
    region, or None where there is none."""
    def visible(values, p):
        v = trilinear(values, p)
        if inside_at is None:
            return outside_drawn(v)
        return np.where(inside_at(p), inside_drawn(v), outside_drawn(v))
    return visible


def surface_normal(values, index_to_world, point, inside, radius_voxels=2.0):
    """Outward unit normal at a surface point: the smoothed gradient of the voxels near it
    that are inside the object.

    Gradients (central differences) are averaged with Gaussian weights over the inside
    voxels only, so air next to a silhouette edge cannot tilt the normal and noise averages
    out; windows cut off by the volume's box need no special care. `inside(values_block) ->
    bool array` decides which voxels belong to the object.
    """
    world_to_index = np.linalg.inv(np.asarray(index_to_world))
    p = world_to_index[:3, :3] @ point + world_to_index[:3, 3]
    r = int(np.ceil(2 * radius_voxels))
    n = np.array(values.shape)
    lo = np.maximum(np.floor(p).astype(int) - r, 0)
    hi = np.minimum(np.floor(p).astype(int) + r + 1, n - 1)
    block = values[lo[0]:hi[0] + 1, lo[1]:hi[1] + 1, lo[2]:hi[2] + 1]
    if min(block.shape) < 2:
        return None
    grid = np.stack(np.meshgrid(*[np.arange(a, b + 1) for a, b in zip(lo, hi)], indexing="ij"), -1)
    w = np.exp(-np.sum((grid - p) ** 2, -1) / (2 * radius_voxels ** 2)) * inside(block)
    if w.sum() <= 0:
        return None
    grad = np.stack(np.gradient(block.astype(np.float64)), -1)
    mean = np.tensordot(w, grad, axes=3) / w.sum()           # index space, points into the object
    normal = world_to_index[:3, :3].T @ (-mean)              # gradients are covectors
    norm = np.linalg.norm(normal)
    return normal / norm if norm > 0 else None


def rotation_to(normal):
    """Unit quaternion (w, x, y, z) that turns +Z onto `normal` (the flat brush's height axis)."""
    n = np.asarray(normal, np.float64)
    n = n / np.linalg.norm(n)
    z = np.array([0.0, 0.0, 1.0])
    c = float(z @ n)
    if c < -0.999999:
        return (0.0, 1.0, 0.0, 0.0)
    axis = np.cross(z, n)
    w = 1.0 + c
    q = np.array([w, *axis])
    return tuple(q / np.linalg.norm(q))


def range_around(values, index_to_world, point, data_range, radius_voxels=2):
    """Visible range centred on the value at a world point, as wide as four local standard deviations
    (at least 2% of the data range): the range eyedropper."""
    world_to_index = np.linalg.inv(index_to_world)
    p = world_to_index[:3, :3] @ np.asarray(point) + world_to_index[:3, 3]
    centre = float(trilinear(values, p[None])[0])
    lo = np.maximum(np.round(p).astype(int) - radius_voxels, 0)
    hi = np.minimum(np.round(p).astype(int) + radius_voxels, np.array(values.shape) - 1)
    spread = float(values[lo[0]:hi[0] + 1, lo[1]:hi[1] + 1, lo[2]:hi[2] + 1].std())
    width = max(4.0 * spread, 0.02 * (data_range[1] - data_range[0]))
    return centre - width / 2, centre + width / 2
