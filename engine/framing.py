"""Camera placement that frames a volume (bpy-free).

What is framed is the visible content: the hull of the macro cells some style can see
(visible_points, from volume/macro.py's cells), not the grid's box, whose margins of air or of
values outside the window would leave the subject small in the frame; the whole box where
nothing is visible. A still (orbit_camera) is fitted to its own view, a turntable
(camera_paths) keeps the distance its widest frame needs; both look at the content's centre,
and every still of an orbit shares one clip range. A view's own fit with the centre off the
view axis (fit_view, fit_ortho) serves Frame Label / Frame Envelope."""

import math

import numpy as np

from ..envelope import field
from ..volume import macro


def box_corners(index_to_world, shape):
    """World positions of the 8 corners of the voxel-cell box [-0.5, n - 0.5]."""
    lo = np.full(3, -0.5)
    hi = np.asarray(shape, dtype=np.float64) - 0.5
    corners = np.array([[hi[0] if i & 1 else lo[0], hi[1] if i & 2 else lo[1], hi[2] if i & 4 else lo[2], 1.0]
                        for i in range(8)])
    return (corners @ np.asarray(index_to_world).T)[:, :3]


def fit_distance(radius, fov_deg, aspect=1.0):
    """Distance at which a sphere of `radius` fits the frame of a camera whose field of view fov_deg
    spans the frame's longer side (Blender's sensor fit 'AUTO'); aspect is width / height. The
    sphere must fit the narrower side, whose half-angle is atan(tan(fov / 2) / long-to-short ratio)."""
    ratio = max(aspect, 1.0 / aspect)
    half_narrow = math.atan(math.tan(math.radians(fov_deg) / 2) / ratio)
    return radius / math.sin(half_narrow)


def orbit_camera(points, azimuth_deg, elevation_deg, fov_deg, margin=1.05, aspect=1.0, clip_corners=None):
    """Camera location, look-at matrix (camera to world) and clip range framing the points (the
    visible content's extent_points, or a box's corners) from an orbit around their box centre.

    Azimuth 0 looks from -Y (Blender's front view), 90 from +X; elevation lifts toward +Z. The
    distance is the least at which this view holds every point inside the frame less the margin
    (orbit_distance); the clip range holds clip_corners (default: the points) from any azimuth of
    the orbit at its own distance, so that one clip range serves every camera of the orbit."""
    centre = box_centre(points)
    tan_x, tan_y = frame_tangents(fov_deg, aspect)
    distance = orbit_distance(points, centre, elevation_deg, [azimuth_deg], tan_x, tan_y, margin)
    around = list(orbit_distances(points, centre, elevation_deg, np.arange(ORBIT_SAMPLES) * 360.0 / ORBIT_SAMPLES,
                                  tan_x, tan_y, margin))
    rotation = orbit_rotation(azimuth_deg, elevation_deg)
    location = centre + distance * rotation[:, 2]
    cam_to_world = np.eye(4)
    cam_to_world[:3, :3], cam_to_world[:3, 3] = rotation, location
    corners = points if clip_corners is None else clip_corners
    near = sphere_clip(corners, centre, min(around + [distance]))[0]
    far = sphere_clip(corners, centre, max(around + [distance]))[1]
    return location, cam_to_world, (near, far)


# -- what to frame: the visible content ------------------------------------------------------------

def voxel_bounds(n):
    """Boundaries (n + 1) of the voxels' cells along an axis: voxel v spans [v - 0.5, v + 0.5]."""
    return np.arange(n + 1, dtype=np.float64) - 0.5


def cell_bounds(n, edge):
    """Boundaries of the macro cells along an axis of n voxels, edge voxels a cell (volume/macro.py):
    cell c holds the samples at index positions [c edge, (c + 1) edge]; the first reaches to the box
    face -0.5 and the last to n - 0.5, where positions clamp into them (the shader's cell_of)."""
    cells = -(-max(n - 1, 1) // int(edge))
    bounds = np.arange(cells + 1, dtype=np.float64) * edge
    bounds[0], bounds[-1] = -0.5, n - 0.5
    return bounds


MAX_BLOCKS = 64     # extent_points coarsens a mask to at most this many blocks along each axis of its box


def extent_points(mask, bounds):
    """Points whose convex hull holds every true element of a 3D boolean grid, None when none is:
    element (a, b, c) is the box [bounds[0][a], bounds[0][a + 1]] x ... (index space). Per (a, b)
    column only its first and last true element count, and per grid line along c the lowest and
    highest of the columns around it: the hull of the columns' boxes, at most 2 (A + 1) (B + 1)
    points. A mask wider than MAX_BLOCKS elements along an axis of its own box is coarsened to
    blocks of whole elements first (each block true where one of its elements is): the hull grows
    by less than a block."""
    mask = np.asarray(mask, bool)
    used = [np.flatnonzero(mask.any(axis=tuple(a for a in range(3) if a != axis))) for axis in range(3)]
    if any(len(u) == 0 for u in used):
        return None
    lo = [int(u[0]) for u in used]
    hi = [int(u[-1]) + 1 for u in used]
    mask = mask[lo[0]:hi[0], lo[1]:hi[1], lo[2]:hi[2]]
    steps = [max(1, -(-(h - l) // MAX_BLOCKS)) for l, h in zip(lo, hi)]
    blocks = [-(-(h - l) // s) for l, h, s in zip(lo, hi, steps)]
    padded = np.zeros([b * s for b, s in zip(blocks, steps)], bool)
    padded[:mask.shape[0], :mask.shape[1], :mask.shape[2]] = mask
    coarse = padded.reshape(blocks[0], steps[0], blocks[1], steps[1], blocks[2], steps[2]).any(axis=(1, 3, 5))
    edges = [np.asarray(b, np.float64)[np.minimum(l + np.arange(n + 1) * s, h)]
             for b, l, h, s, n in zip(bounds, lo, hi, steps, blocks)]
    column = coarse.any(axis=2)
    first = np.argmax(coarse, axis=2)
    last = coarse.shape[2] - 1 - np.argmax(coarse[..., ::-1], axis=2)
    bottom = np.where(column, edges[2][first], np.inf)
    top = np.where(column, edges[2][last + 1], -np.inf)
    # grid line (i, j) touches the columns (i - 1 .. i, j - 1 .. j)
    node_bottom = np.full((blocks[0] + 1, blocks[1] + 1), np.inf)
    node_top = np.full_like(node_bottom, -np.inf)
    for di in (0, 1):
        for dj in (0, 1):
            view = (slice(di, di + blocks[0]), slice(dj, dj + blocks[1]))
            node_bottom[view] = np.minimum(node_bottom[view], bottom)
            node_top[view] = np.maximum(node_top[view], top)
    i, j = np.nonzero(np.isfinite(node_bottom))
    x, y = edges[0][i], edges[1][j]
    return np.concatenate([np.column_stack([x, y, node_bottom[i, j]]), np.column_stack([x, y, node_top[i, j]])])


VOXEL_HULL_MAX = 1 << 22     # voxels up to which visible_points works from the voxels themselves


def visible_points(cells, cell_size, shape, intervals, values=None):
    """Index-space points whose hull holds every sample some style can see: the macro cells whose
    [min, max] meets one of the visible intervals (the cells the march does not skip, so the frame
    holds all it draws); None when no cell is visible. With the values of a volume of at most
    VOXEL_HULL_MAX voxels, from the voxels instead (sample_visible: a cell of 8 voxels is a large
    part of a small volume, and its hull would leave the subject small in the frame)."""
    if values is not None and values.size <= VOXEL_HULL_MAX and min(values.shape) >= 2:
        return extent_points(sample_visible(values, intervals), [cube_bounds(n) for n in values.shape])
    mask = macro.visible_cells(np.asarray(cells), tuple(intervals))
    return extent_points(mask, [cell_bounds(n, e) for n, e in zip(shape, cell_size)])


def sample_visible(values, intervals):
    """(n - 1) per axis booleans: the unit cubes between 8 voxel centres where a trilinear sample may be
    visible (their values' [min, max] meets an interval: a sample takes a value in between)."""
    n = values.shape
    corners = [values[a:n[0] - 1 + a, b:n[1] - 1 + b, c:n[2] - 1 + c] for a in (0, 1) for b in (0, 1) for c in (0, 1)]
    lowest, highest = np.minimum.reduce(corners), np.maximum.reduce(corners)
    drawn = np.zeros(lowest.shape, bool)
    for low, high in intervals:
        drawn |= (highest >= low) & (lowest <= high)
    return drawn


def cube_bounds(n):
    """Boundaries of the n - 1 unit cubes between voxel centres along an axis: cube c spans [c, c + 1];
    the first reaches to the box face -0.5 and the last to n - 0.5, where samples clamp into them."""
    bounds = np.arange(n, dtype=np.float64)
    bounds[0], bounds[-1] = -0.5, n - 0.5
    return bounds


ENVELOPE_SAMPLES = 64     # field samples along the longest side of an envelope's reach (surface_points)


def surface_points(elements, threshold, samples=ENVELOPE_SAMPLES):
    """World points whose hull holds an envelope's inside (its field above threshold), from the field
    sampled on a grid over the reach of its positive elements (samples points along the longest side):
    each inside sample's cell of the grid, so the hull misses the surface by less than a cell where it
    runs between samples. None when no sample is inside."""
    positive = np.flatnonzero(np.asarray(elements.strength) > 0)
    if len(positive) == 0:
        return None
    reach = elements.subset(positive)
    half = field.local_reach(reach.kind, reach.radius, reach.size)
    local_corners = field.CORNER_SIGNS[None] * half[:, None, :]
    local_to_world = np.linalg.inv(reach.world_to_local)
    world = np.einsum("nij,nkj->nki", local_to_world[:, :3, :3], local_corners) + local_to_world[:, None, :3, 3]
    lo, hi = world.reshape(-1, 3).min(axis=0), world.reshape(-1, 3).max(axis=0)
    spacing = max(float((hi - lo).max()), 1e-30) / (samples - 1)
    shape = tuple(int(n) for n in np.ceil((hi - lo) / spacing).astype(int) + 1)
    grid_to_world = np.diag([spacing, spacing, spacing, 1.0])
    grid_to_world[:3, 3] = lo
    # a FieldGrid with a texel per grid point (its volume is the grid itself)
    grid = field.FieldGrid(shape, grid_to_world, resolution=max(shape))
    inside = grid.bake(elements) > threshold
    points = extent_points(inside, [voxel_bounds(n) for n in shape])
    return None if points is None else to_world(grid_to_world, points)


def to_world(index_to_world, points):
    points = np.asarray(points, np.float64)
    matrix = np.asarray(index_to_world, np.float64)
    return points @ matrix[:3, :3].T + matrix[:3, 3]


# -- how to frame it ---------------------------------------------------------------------------------

def frame_tangents(fov_deg, aspect):
    """tan of the frame's half-angles (horizontal, vertical) of a camera whose field of view spans
    the longer side (sensor fit 'AUTO'); aspect is width / height."""
    long_side = math.tan(math.radians(fov_deg) / 2)
    return (long_side, long_side / aspect) if aspect >= 1.0 else (long_side * aspect, long_side)


def box_centre(points):
    points = np.asarray(points, np.float64)
    return (points.min(axis=0) + points.max(axis=0)) / 2


def fit_view(points, rotation, tan_x, tan_y, margin=1.05):
    """(centre, distance) of a perspective view with this rotation (3x3, camera to world: right,
    up, back) whose eye, at centre + distance * back, sees every point inside the frame less the
    margin, centred: the extremes on each side are as far from the frame's middle, and they touch
    the frame (divided by margin) along the side that binds. centre lies in the plane through the
    points' box centre facing the view (a 3D view's view_location, the pivot it orbits around).

    A point at (x, y, z) in the view's axes from the box centre is in frame when
    |x - ox| <= a (t - z) with a = tan_x / margin: the least t for which some ox fits every point
    is (max(x + a z) - min(x - a z)) / 2a, with ox halfway between the two."""
    rotation = np.asarray(rotation, np.float64)[:3, :3]
    base = box_centre(points)
    x, y, z = ((np.asarray(points, np.float64) - base) @ rotation).T
    distance, offset = 0.0, np.zeros(3)
    for axis, coordinate, tangent in ((0, x, tan_x), (1, y, tan_y)):
        a = tangent / margin
        high, low = float(np.max(coordinate + a * z)), float(np.min(coordinate - a * z))
        distance = max(distance, (high - low) / (2 * a))
        offset[axis] = (high + low) / 2
    depth = float(np.ptp(z)) + float(np.ptp(x)) + float(np.ptp(y))
    distance = max(distance, float(z.max()) + 1e-6 * max(depth, 1e-30))     # a point at the eye: a flat set
    return base + rotation @ offset, distance


def fit_ortho(points, rotation, aspect, margin=1.05):
    """(centre, half height) of an orthographic view with this rotation that holds every point, centred,
    with the margin: the half width is aspect times the half height."""
    rotation = np.asarray(rotation, np.float64)[:3, :3]
    base = box_centre(points)
    x, y, _ = ((np.asarray(points, np.float64) - base) @ rotation).T
    offset = np.array([(x.max() + x.min()) / 2, (y.max() + y.min()) / 2, 0.0])
    half = max(float(np.ptp(y)) / 2, float(np.ptp(x)) / 2 / aspect) * margin
    return base + rotation @ offset, max(half, 1e-12)


def orbit_rotation(azimuth_deg, elevation_deg):
    """Camera-to-world rotation (right, up, back) of a view from azimuth / elevation toward the centre:
    azimuth 0 looks from -Y (Blender's front view), 90 from +X; elevation lifts toward +Z."""
    az, el = math.radians(azimuth_deg), math.radians(elevation_deg)
    back = np.array([math.sin(az) * math.cos(el), -math.cos(az) * math.cos(el), math.sin(el)])
    up_hint = np.array([0.0, 0.0, 1.0]) if abs(back[2]) < 0.999 else np.array([0.0, 1.0, 0.0])
    right = np.cross(up_hint, back)
    right /= np.linalg.norm(right)
    return np.column_stack([right, np.cross(back, right), back])


def orbit_rotations(azimuths_deg, elevation_deg):
    """orbit_rotation for many azimuths at one elevation, (n, 3, 3): right = (cos az, sin az, 0) is
    the normalised cross product of +Z and the back axis, up = back x right."""
    azimuths = np.atleast_1d(np.asarray(azimuths_deg, np.float64))
    if abs(math.sin(math.radians(elevation_deg))) >= 0.999:       # looking straight up or down
        return np.stack([orbit_rotation(a, elevation_deg) for a in azimuths])
    az, el = np.radians(azimuths), math.radians(elevation_deg)
    back = np.stack([np.sin(az) * math.cos(el), -np.cos(az) * math.cos(el), np.full_like(az, math.sin(el))], -1)
    right = np.stack([np.cos(az), np.sin(az), np.zeros_like(az)], -1)
    return np.stack([right, np.cross(back, right), back], axis=-1)


ORBIT_SAMPLES = 360     # azimuths (one a degree) an orbit's distance is fitted over


def orbit_distances(points, centre, elevation_deg, azimuths_deg, tan_x, tan_y, margin=1.05):
    """For each azimuth, the least distance from centre at which the view looking at centre from it (at
    this elevation) sees every point inside the frame less the margin: a point at (x, y, z) in the
    view's axes from centre is inside where z + max(|x| / a_x, |y| / a_y) <= distance, a = tan / margin."""
    rel = np.asarray(points, np.float64) - np.asarray(centre, np.float64)
    ax, ay = tan_x / margin, tan_y / margin
    azimuths = np.atleast_1d(np.asarray(azimuths_deg, np.float64))
    out = np.empty(len(azimuths))
    for start in range(0, len(azimuths), 32):       # (32, points, 3) at a time
        rotations = orbit_rotations(azimuths[start:start + 32], elevation_deg)
        view = np.einsum("pk,akj->apj", rel, rotations)
        fit = view[..., 2] + np.maximum(np.abs(view[..., 0]) / ax, np.abs(view[..., 1]) / ay)
        out[start:start + 32] = fit.max(axis=1)
    extent = float(np.linalg.norm(np.ptp(rel, axis=0)))
    return np.maximum(out, 1e-6 * max(extent, 1e-30))


def orbit_distance(points, centre, elevation_deg, azimuths_deg, tan_x, tan_y, margin=1.05):
    """The least distance from centre at which the views from every one of the azimuths hold the points
    (orbit_distances' largest): one distance for a whole orbit, as a turntable keeps."""
    return float(orbit_distances(points, centre, elevation_deg, azimuths_deg, tan_x, tan_y, margin).max())


def sphere_clip(corners, centre, distance):
    """Clip range (near, far) of an eye at distance from centre that keeps the corners' sphere about centre
    between the planes, whatever the view's direction (one range for a whole orbit); near never below a
    thousandth of the distance (the eye may be inside the box)."""
    radius = float(np.linalg.norm(np.asarray(corners, np.float64) - np.asarray(centre, np.float64), axis=1).max())
    return max(distance - radius, distance * 1e-3), distance + radius
