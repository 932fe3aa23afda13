"""Slice planes (MPR), bpy-free: a slice's rectangle in the world, the three orthogonal slices through a
point in patient axes, and the 2D image of the scan on a slice (the sidebar's previews).

A slice is a rectangle given by its plane frame F (4 x 4, world): columns U and V, the rectangle's half
axes (its x and y, image right and up), N, the unit normal U x V, and C, its centre. The point at
rectangle coordinates (x, y) is F (x, y, 0, 1), x and y in [-1, 1] on it; inverse(F) maps a world point
to (x, y, z), z its signed world distance from the plane. The ray march (gpu_shaders/slices.glsl) reads
the rows of inverse(F).

Patient axes are the volume object's own (volume/orientation.py: an imported scan's object space is
LPS millimetres, +X left, +Y posterior, +Z superior), turned into the world by the object's matrix.
"""

import numpy as np

from .sampling import trilinear

# The orthogonal slices in patient (LPS) axes: (image right, image up), as radiologists show them.
# Axial: seen from the feet, the patient's left on the image's right, anterior up (normal inferior).
# Coronal: seen from the front, left on the right, superior up (normal anterior).
# Sagittal: seen from the patient's left, anterior on the left, superior up (normal left).
ORTHOGONAL = (("Axial", (1.0, 0.0, 0.0), (0.0, -1.0, 0.0)),
              ("Coronal", (1.0, 0.0, 0.0), (0.0, 0.0, 1.0)),
              ("Sagittal", (0.0, 1.0, 0.0), (0.0, 0.0, 1.0)))

PREVIEW_SIZE = 160                  # pixels of a preview along the rectangle's longer side
OUTSIDE_GREY = 0.11                 # preview pixels outside the volume (the panel's background)
CROSSHAIR = (1.0, 0.8, 0.1, 1.0)    # the 3D cursor's lines on a preview


class SliceError(ValueError):
    """One line for the user."""


def plane_frame(matrix_world, centre=(0.0, 0.0, 0.0), half_extents=(1.0, 1.0)):
    """F of the rectangle centred at `centre` in an object's space, half_extents along its local x and
    y, placed by the object's matrix_world (its scale, rotation and shear included)."""
    m = np.asarray(matrix_world, np.float64)
    u = m[:3, 0] * half_extents[0]
    v = m[:3, 1] * half_extents[1]
    n = np.cross(u, v)
    length = np.linalg.norm(n)
    if not length > 1e-12 * max(np.linalg.norm(u) * np.linalg.norm(v), 1e-300):
        raise SliceError("the slice's rectangle has no area (a zero size or scale)")
    f = np.eye(4)
    f[:3, 0], f[:3, 1], f[:3, 2] = u, v, n / length
    f[:3, 3] = (m @ np.append(np.asarray(centre, np.float64), 1.0))[:3]
    return f


def rectangle_of_points(points):
    """(centre, (half x, half y)) of a plane mesh's vertices in its own space: the bounding box in x and
    y (the plane at the box's middle in z)."""
    p = np.asarray(points, np.float64).reshape(-1, 3)
    if len(p) == 0:
        raise SliceError("the slice's mesh has no vertices")
    lo, hi = p.min(axis=0), p.max(axis=0)
    return 0.5 * (lo + hi), (0.5 * (hi[0] - lo[0]), 0.5 * (hi[1] - lo[1]))


def world_to_plane(frame):
    """inverse(F): world point -> (x, y, z) rectangle coordinates and distance."""
    return np.linalg.inv(np.asarray(frame, np.float64))


def camera_side(to_plane, view, proj):
    """The side of a slice's plane the camera is on (+1, -1; 0 on it), for the cut: a perspective
    camera's eye, an orthographic camera's incoming direction."""
    to_plane = np.asarray(to_plane, np.float64)
    camera_to_world = np.linalg.inv(np.asarray(view, np.float64))
    if abs(np.asarray(proj, np.float64)[3, 3] - 1.0) < 1e-9:      # orthographic: rays run along -Z
        return float(np.sign(to_plane[2, :3] @ camera_to_world[:3, 2]))
    return float(np.sign(to_plane[2] @ np.append(camera_to_world[:3, 3], 1.0)))


def patient_axes(object_to_world):
    """The world directions (unit, right-handed, orthonormal) of the patient's +L, +P, +S axes: the
    object's x, y, z axes, orthonormalised (Gram-Schmidt from z, then y)."""
    m = np.asarray(object_to_world, np.float64)[:3, :3]
    s = m[:, 2] / np.linalg.norm(m[:, 2])
    p = m[:, 1] - (m[:, 1] @ s) * s
    p /= np.linalg.norm(p)
    return np.cross(p, s), p, s


def box_corners(index_to_world, shape):
    """World positions (8, 3) of the voxel box [-0.5, n - 0.5]'s corners."""
    n = np.asarray(shape, np.float64)
    corners = np.array([[(-0.5, n[a] - 0.5)[(c >> a) & 1] for a in range(3)] + [1.0] for c in range(8)])
    return (corners @ np.asarray(index_to_world, np.float64).T)[:, :3]


def inside_box(index_to_world, shape, point):
    """Whether a world point lies in the voxel box."""
    p = (np.linalg.inv(np.asarray(index_to_world, np.float64)) @ np.append(np.asarray(point, np.float64), 1.0))[:3]
    return bool(np.all(p >= -0.5) and np.all(p <= np.asarray(shape) - 0.5))


def orthogonal_slices(object_to_world, index_to_world, shape, point):
    """The axial, coronal and sagittal slices through a world point: (name, matrix_world, (half x, half
    y)) each, matrix_world with unit axes (image right, up, normal) and its origin at the rectangle's
    centre, the rectangle covering the voxel box's extent in its plane."""
    axes = np.stack(patient_axes(object_to_world), axis=1)     # columns L, P, S
    corners = box_corners(index_to_world, shape)
    point = np.asarray(point, np.float64)
    out = []
    for name, right, up in ORTHOGONAL:
        u, v = axes @ right, axes @ up
        n = np.cross(u, v)
        a, b = corners @ u, corners @ v
        centre = point + (0.5 * (a.min() + a.max()) - point @ u) * u + (0.5 * (b.min() + b.max()) - point @ v) * v
        m = np.eye(4)
        m[:3, 0], m[:3, 1], m[:3, 2], m[:3, 3] = u, v, n, centre
        out.append((name, m, (0.5 * (a.max() - a.min()), 0.5 * (b.max() - b.min()))))
    return out


def preview_size(frame, longest=PREVIEW_SIZE):
    """(width, height) pixels of a slice's image, the rectangle's aspect kept."""
    frame = np.asarray(frame, np.float64)
    w, h = np.linalg.norm(frame[:3, 0]), np.linalg.norm(frame[:3, 1])
    if w >= h:
        return longest, max(1, int(round(longest * h / w)))
    return max(1, int(round(longest * w / h))), longest


def pixel_coordinates(size):
    """Rectangle coordinates (h, w, 2) of the pixel centres of a (width, height) image, row 0 at the
    bottom (Blender's pixel order)."""
    width, height = size
    x = -1.0 + (np.arange(width) + 0.5) * 2.0 / width
    y = -1.0 + (np.arange(height) + 0.5) * 2.0 / height
    return np.stack(np.meshgrid(x, y), axis=-1)


def index_positions(frame, index_to_world, xy):
    """Index-space positions (..., 3) of rectangle coordinates xy (..., 2)."""
    to_index = np.linalg.inv(np.asarray(index_to_world, np.float64)) @ np.asarray(frame, np.float64)
    xy = np.asarray(xy, np.float64)
    return xy[..., 0:1] * to_index[:3, 0] + xy[..., 1:2] * to_index[:3, 1] + to_index[:3, 3]


def sample(values, p, nearest=False):
    """The volume at index positions p (..., 3): trilinear, clamped to the edge (the march's
    sample_volume), or the nearest voxel."""
    if nearest:
        top = np.array(values.shape) - 1
        i = np.clip(np.floor(np.asarray(p) + 0.5), 0, top).astype(np.int64)
        return np.asarray(values)[i[..., 0], i[..., 1], i[..., 2]].astype(np.float64)
    return trilinear(values, np.asarray(p, np.float64))


def resample(values, index_to_world, frame, size, nearest=False):
    """The scan on a slice: (values (h, w), inside (h, w)) at the pixel centres of a (width, height)
    image of the rectangle; inside: the pixel lies in the voxel box (values there are meaningless
    outside it)."""
    p = index_positions(frame, index_to_world, pixel_coordinates(size))
    inside = np.all((p >= -0.5) & (p <= np.array(values.shape) - 0.5), axis=-1)
    return sample(values, p, nearest), inside


def value_at(values, index_to_world, point, nearest=False):
    """The scan's value at a world point, None outside the voxel box."""
    p = (np.linalg.inv(np.asarray(index_to_world, np.float64)) @ np.append(np.asarray(point, np.float64), 1.0))[:3]
    if np.any(p < -0.5) or np.any(p > np.array(values.shape) - 0.5):
        return None
    return float(sample(values, p, nearest))


def plane_coordinates(frame, point):
    """(x, y, z) of a world point: on the rectangle where |x|, |y| <= 1, z its distance from the plane."""
    return world_to_plane(frame) @ np.append(np.asarray(point, np.float64), 1.0)


def point_on_plane(frame, x, y):
    """The world point at rectangle coordinates (x, y)."""
    return (np.asarray(frame, np.float64) @ np.array([x, y, 0.0, 1.0]))[:3]


def window_colours(values, low, high, ramp=None):
    """RGB (..., 3) of values through a window [low, high]: grey, or a ramp's texels (reference/ramp.py
    table) over it."""
    f = np.clip((np.asarray(values, np.float64) - low) / max(high - low, 1e-30), 0.0, 1.0)
    if ramp is None:
        return np.repeat(f[..., None], 3, axis=-1)
    from ..reference.ramp import at
    return at(np.asarray(ramp, np.float64), f.ravel())[:, :3].reshape(f.shape + (3,))


def preview_pixels(values, inside, low, high, ramp=None, crosshair=None):
    """RGBA float32 (h, w, 4) of a resampled slice: its window's colours where the pixel lies in the
    volume, the background outside, and the 3D cursor's lines through crosshair (its rectangle
    coordinates x, y; None or off the rectangle: none)."""
    pixels = np.ones(values.shape + (4,), np.float32)
    pixels[..., :3] = np.where(inside[..., None], window_colours(values, low, high, ramp), OUTSIDE_GREY)
    if crosshair is not None:
        height, width = values.shape
        x, y = crosshair[0], crosshair[1]
        if abs(x) <= 1.0 and abs(y) <= 1.0:
            column = min(int((x + 1.0) * 0.5 * width), width - 1)
            row = min(int((y + 1.0) * 0.5 * height), height - 1)
            pixels[:, column] = CROSSHAIR
            pixels[row, :] = CROSSHAIR
    return pixels
