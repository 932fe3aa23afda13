"""Blender's metaball field in numpy (source/blender/blenkernel/intern/mball_tessellate.cc).

For an element with transform T (element space -> world), radius R and
stiffness s: q = T^-1 p, shaped by type, d = 1 - |q|^2 / R^2, f = s d^3 where
d >= 0; negative elements subtract; inside is where the sum exceeds the
metaball's threshold. Working in world space makes the basis object of a
metaball family irrelevant: its transform cancels out.
"""

from dataclasses import dataclass

import numpy as np

# Blender's MetaElem type codes, as foreach_get returns them
BALL, CAPSULE, PLANE, ELLIPSOID, CUBE = 0, 4, 5, 6, 7
TYPE_CODES = {"BALL": BALL, "CAPSULE": CAPSULE, "PLANE": PLANE, "ELLIPSOID": ELLIPSOID, "CUBE": CUBE}
MAX_STIFFNESS = 10.0   # Blender clamps stiffness: larger values only look worse
DEFAULT_STIFFNESS = 2.0   # Blender's MetaElement.stiffness default, and the brush's
DEFAULT_THRESHOLD = 0.6   # Blender's MetaBall.threshold default, and new envelopes'


def enclosed_fraction(threshold, stiffness):
    """Surface radius / element radius of an isolated ball.

    s d^3 = threshold at d = 1 - (r / R)^2, so r / R = sqrt(1 - (threshold / s)^(1/3));
    0 when the ball's peak s does not exceed the threshold (it encloses nothing).
    """
    s = min(float(stiffness), MAX_STIFFNESS)
    if s <= 0.0 or threshold >= s:
        return 0.0
    return float(np.sqrt(1.0 - (max(float(threshold), 0.0) / s) ** (1.0 / 3.0)))


def element_radius(enclosed, threshold, stiffness):
    """The element radius R whose isolated ball encloses radius `enclosed` (the brush size the user sees)."""
    fraction = enclosed_fraction(threshold, stiffness)
    if fraction == 0.0:
        raise ValueError(f"a stiffness of {stiffness:g} encloses nothing at threshold {threshold:g}: "
                         "raise the stiffness or lower the MetaBall's threshold")
    return float(enclosed) / fraction


def enclosed_radius(radius, threshold, stiffness):
    """The radius an isolated ball of element radius `radius` encloses (inverse of element_radius)."""
    return float(radius) * enclosed_fraction(threshold, stiffness)


@dataclass
class Elements:
    """A metaball's elements as arrays, in world space; n elements."""
    world_to_local: np.ndarray   # (n, 4, 4)
    radius: np.ndarray           # (n,)
    strength: np.ndarray         # (n,) signed, clamped stiffness
    kind: np.ndarray             # (n,) int type codes
    size: np.ndarray             # (n, 3)

    def __len__(self):
        return len(self.radius)

    @classmethod
    def empty(cls):
        return cls(np.zeros((0, 4, 4)), np.zeros(0), np.zeros(0), np.zeros(0, int), np.zeros((0, 3)))

    def subset(self, index):
        return Elements(self.world_to_local[index], self.radius[index], self.strength[index],
                        self.kind[index], self.size[index])


def quaternion_matrix(q):
    """3x3 rotation of unit quaternions (..., 4) given as (w, x, y, z)."""
    q = np.asarray(q, dtype=np.float64)
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    w, x, y, z = np.moveaxis(q, -1, 0)
    return np.stack([
        np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
        np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
        np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1),
    ], -2)


def make_elements(object_matrix, co, rotation, radius, stiffness, kind, size, negative, hidden=None):
    """Elements of one metaball object from its per-element arrays (as foreach_get gives them).

    Hidden elements and elements with a radius <= 0 are dropped (they add nothing).
    """
    co = np.asarray(co, np.float64).reshape(-1, 3)
    n = len(co)
    keep = np.asarray(radius, np.float64).reshape(n) > 0
    if hidden is not None:
        keep &= ~np.asarray(hidden, bool).reshape(n)
    local_to_object = np.tile(np.eye(4), (n, 1, 1))
    local_to_object[:, :3, :3] = quaternion_matrix(np.asarray(rotation, np.float64).reshape(n, 4))
    local_to_object[:, :3, 3] = co
    local_to_world = np.asarray(object_matrix, np.float64) @ local_to_object
    strength = np.minimum(np.asarray(stiffness, np.float64).reshape(n), MAX_STIFFNESS)
    strength = np.where(np.asarray(negative, bool).reshape(n), -strength, strength)
    elements = Elements(np.linalg.inv(local_to_world), np.asarray(radius, np.float64).reshape(n),
                        strength, np.asarray(kind, int).reshape(n), np.asarray(size, np.float64).reshape(n, 3))
    return elements.subset(keep)


def concatenate(parts):
    parts = [p for p in parts if len(p)]
    if not parts:
        return Elements.empty()
    return Elements(*(np.concatenate([getattr(p, f) for p in parts]) for f in
                      ("world_to_local", "radius", "strength", "kind", "size")))


# The local axes each type's size flattens, by Blender's type code: a capsule along x, a plane
# along x and y, a cube along all three (mball_tessellate.cc); the size scales an ellipsoid instead.
FLATTENED_AXES = np.zeros((8, 3), bool)
FLATTENED_AXES[CAPSULE] = (True, False, False)
FLATTENED_AXES[PLANE] = (True, True, False)
FLATTENED_AXES[CUBE] = (True, True, True)


def flattening(kind, size):
    """The size along the local axes that each element's type flattens, 0 along the others (..., 3)."""
    return np.where(FLATTENED_AXES[np.asarray(kind, int)], size, 0.0)


def shape(q, kind, size):
    """Apply the type-dependent shaping to element-space points q (m, 3)."""
    if kind == ELLIPSOID:
        return q / np.where(np.asarray(size) != 0, size, 1e-12)
    if FLATTENED_AXES[kind].any():
        # along an axis that is not flattened this is q itself: sign(q) max(|q| - 0, 0) == q
        return np.sign(q) * np.maximum(np.abs(q) - flattening(kind, size), 0.0)
    return q.copy()


def element_field(elements, i, points):
    """Contribution of element i at world points (m, 3)."""
    m = elements.world_to_local[i]
    q = points @ m[:3, :3].T + m[:3, 3]
    q = shape(q, elements.kind[i], elements.size[i])
    d = 1.0 - np.einsum("ij,ij->i", q, q) / elements.radius[i] ** 2
    return np.where(d > 0.0, elements.strength[i] * d ** 3, 0.0)


def field(elements, points):
    points = np.asarray(points, np.float64).reshape(-1, 3)
    total = np.zeros(len(points))
    for i in range(len(elements)):
        total += element_field(elements, i, points)
    return total


def local_reach(kind, radius, size):
    """Half extents (..., 3), in element space, of the box outside which each element's field is 0:
    the radius, plus the flattening along the flattened axes; an ellipsoid's radius times its size."""
    radius = np.asarray(radius, np.float64)[..., None]
    size = np.abs(np.asarray(size, np.float64))
    return np.where((np.asarray(kind) == ELLIPSOID)[..., None], radius * size, radius + flattening(kind, size))


# The 8 corners of a unit box, as signs of its half extents.
CORNER_SIGNS = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)], np.float64)


def grid_boxes(elements, world_to_grid, shape):
    """Inclusive index boxes (lo, hi), (n, 3) ints each, of the grid points where each element's
    field can be nonzero: the corners of its reach mapped by world_to_grid (world -> the grid's
    index coordinates), floored and ceiled, cut to [0, shape - 1]. An element that misses the grid
    has lo > hi on some axis. Every box of the envelope (field bake, GPU rows, voxel masks) is this one."""
    half = local_reach(elements.kind, elements.radius, elements.size)
    corners_local = CORNER_SIGNS[None] * half[:, None, :]                              # (n, 8, 3)
    local_to_grid = np.asarray(world_to_grid, np.float64) @ np.linalg.inv(elements.world_to_local)
    t = np.einsum("nij,nkj->nki", local_to_grid[:, :3, :3], corners_local) + local_to_grid[:, None, :3, 3]
    lo = np.maximum(np.floor(t.min(axis=1)).astype(int), 0)
    hi = np.minimum(np.ceil(t.max(axis=1)).astype(int), np.array(shape) - 1)
    return lo, hi


class FieldGrid:
    """A grid of field samples covering a volume's cell box [-0.5, n - 0.5] in index space.

    Texel t of a grid with f texels along an axis sits at index position (t + 0.5) n / f - 0.5.
    """

    def __init__(self, volume_shape, index_to_world, resolution=128):
        n = np.asarray(volume_shape, np.float64)
        self.volume_shape = tuple(int(x) for x in volume_shape)
        self.shape = tuple(int(x) for x in np.maximum(np.round(n * resolution / n.max()), 2))
        f = np.asarray(self.shape, np.float64)
        texel_to_index = np.eye(4)
        texel_to_index[:3, :3] = np.diag(n / f)
        texel_to_index[:3, 3] = 0.5 * n / f - 0.5
        self.texel_to_world = np.asarray(index_to_world, np.float64) @ texel_to_index
        self.world_to_texel = np.linalg.inv(self.texel_to_world)

    def world_points(self, lo, hi):
        axes = [np.arange(a, b + 1) for a, b in zip(lo, hi)]
        t = np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, 3).astype(np.float64)
        return t @ self.texel_to_world[:3, :3].T + self.texel_to_world[:3, 3]

    def bake(self, elements, out=None):
        """Field at every texel (reference bake): each element only touches its own reach."""
        out = np.zeros(self.shape, np.float32) if out is None else out
        boxes = grid_boxes(elements, self.world_to_texel, self.shape)
        for i in range(len(elements)):
            self.add(elements, i, out, (boxes[0][i], boxes[1][i]))
        return out

    def add(self, elements, i, out, box=None):
        """Add element i's term to the texels of its box (grid_boxes: computed when not given)."""
        if box is None:
            lo, hi = grid_boxes(elements.subset([i]), self.world_to_texel, self.shape)
            box = (lo[0], hi[0])
        lo, hi = box
        if np.any(lo > hi):
            return
        values = element_field(elements, i, self.world_points(lo, hi))
        out[lo[0]:hi[0] + 1, lo[1]:hi[1] + 1, lo[2]:hi[2] + 1] += values.reshape(tuple(hi - lo + 1))

    def element_rows(self, elements):
        """Per-element float rows in texel space, the GPU bake's input and the cache's diff key:
        texel_to_local (16, column-major), radius^2, strength, type, size (3), box lo (3), box hi (3).
        Elements that cannot reach the grid are left out. Vectorised over the elements."""
        n = len(elements)
        if n == 0:
            return np.zeros((0, 28), np.float32)
        lo, hi = grid_boxes(elements, self.world_to_texel, self.shape)
        keep = np.all(lo <= hi, axis=1)
        texel_to_local = elements.world_to_local @ self.texel_to_world         # (n, 4, 4)
        rows = np.concatenate([
            np.transpose(texel_to_local, (0, 2, 1)).reshape(n, 16),
            (elements.radius ** 2)[:, None], elements.strength[:, None], elements.kind[:, None].astype(np.float64),
            elements.size, lo, hi], axis=1)
        return rows[keep].astype(np.float32)

    def index_to_texel_position(self, p):
        """Continuous texel coordinates of index-space positions (for trilinear lookups)."""
        n = np.asarray(self.volume_shape, np.float64)
        f = np.asarray(self.shape, np.float64)
        return (np.asarray(p) + 0.5) * f / n - 0.5
