"""Cutters: objects that cut a volume open or shape its inside region. The numpy twin of
gpu_shaders/cutters.glsl, and the geometry the snapshot fits to an object. bpy-free.

A cutter is a unit shape in its own space, which world_to_unit maps world points into: a plane (the
half-space z < 0 under its local XY plane: the side its +Z axis points to is kept), a box (|x|, |y|,
|z| <= 1), a sphere (radius 1) or a cylinder (radius 1 about z, |z| <= 1). `invert` swaps the shape
for everything outside it. What it does:
- HIDE: the volume in it is not drawn (nor the envelope's surface): a cut;
- INSIDE: it makes the inside region with the envelope's (or the labels'): the cutters in order, each
  UNION (the region or it), INTERSECT (the region and it) or DIFFERENCE (the region but not it).

Along a ray (world origin o, unit direction d, t in world units, the march's parameter), a shape is
one interval of t, [a, b) (a plane's is a half-line, +-FAR at an open end; a > b where the ray misses
it), found in closed form: no per-sample test. So the part of the ray that every HIDE cutter keeps is
one interval [lo, hi] (planes, inverted shapes) less the holes [a, b) of the others (a shape the ray
passes through), and the INSIDE cutters' state changes only at their interval ends. The march (and
this twin) clips its samples to the interval, jumps over the holes, and re-decides the region at the
ends (events, as the envelope's crossings are).

A cap is drawn where the kept part of the ray begins on a capping cutter's surface (the interval's
start, a hole's far end): greyscale over the cutter's window (cap_low, cap_high) where the value is at
or above cap_low, or the region style's colour ramp (where it has one) where the style sees the value;
opaque, flat shaded (0.25 + 0.75 |n . d| with the shape's own normal); the ray ends there. Where the
value is below the window (air) or unseen, the cut stays open.
"""

from dataclasses import dataclass

import numpy as np

from ..constants import (CUT_DIFFERENCE, CUT_HIDE, CUT_INTERSECT, CUT_UNION, CUTTER_BOX, CUTTER_CYLINDER,
                         CUTTER_PLANE, CUTTER_SPHERE, MAX_CUTTERS)

SHAPES = {"PLANE": CUTTER_PLANE, "BOX": CUTTER_BOX, "SPHERE": CUTTER_SPHERE, "CYLINDER": CUTTER_CYLINDER}
OPERATIONS = {"UNION": CUT_UNION, "INTERSECT": CUT_INTERSECT, "DIFFERENCE": CUT_DIFFERENCE}
CAPS = ("NONE", "GREY", "RAMP")
FAR = 1.0e30          # an open end of an interval (the shader's NO_HIT)

# Object types that have no shape to cut with
SHAPELESS = frozenset({'VOLUME', 'CAMERA', 'LIGHT', 'SPEAKER', 'LIGHT_PROBE'})
# Empty display types and the shape they stand for (others: a plane through the empty, normal +Z)
EMPTY_SHAPES = {"CUBE": "BOX", "SPHERE": "SPHERE", "CIRCLE": "CYLINDER"}


@dataclass(frozen=True)
class Cutter:
    shape: str                      # a key of SHAPES
    world_to_unit: np.ndarray       # 4 x 4: world points to the unit shape's space
    invert: bool = False
    action: str = "HIDE"            # 'HIDE' or 'INSIDE'
    combine: str = "UNION"          # with INSIDE: a key of OPERATIONS
    cap: str = "NONE"               # with HIDE: one of CAPS
    cap_low: float = 0.0            # the greyscale cap's window, data units
    cap_high: float = 1.0
    name: str = ""                  # the object's, for messages
    cut_normal: bool = True         # its surface's normal shades the samples next to it (reference/cut_normals.py)

    @property
    def operation(self):
        return CUT_HIDE if self.action == "HIDE" else OPERATIONS[self.combine]

    @property
    def makes_holes(self):
        """A HIDE cutter whose kept part of a ray may be two pieces (the ray passes through it)."""
        return self.action == "HIDE" and not self.invert and self.shape != "PLANE"

    @property
    def caps(self):
        return self.action == "HIDE" and self.cap != "NONE"


def shape_of(object_type, empty_display_type, extents):
    """The shape an object stands for where its cutter says AUTO: an Empty's by its display (Cube a
    box, Sphere a sphere, Circle a cylinder, any other a plane), a flat object (its bounding box thinner
    than 1e-6 of its size along one axis: a plane mesh) a plane, any other object its box."""
    if object_type == 'EMPTY':
        return EMPTY_SHAPES.get(empty_display_type, "PLANE")
    extents = np.abs(np.asarray(extents, np.float64))
    return "PLANE" if extents.min() <= 1e-6 * max(extents.max(), 1e-30) else "BOX"


def fit_box(shape, lo, hi):
    """unit_to_local (4 x 4): the unit shape fitted to an object's local bounding box [lo, hi]: the
    box itself, the ellipsoid and the z-axis cylinder inscribed in it; a plane through its centre
    whose normal is the box's thinnest axis."""
    lo, hi = np.asarray(lo, np.float64), np.asarray(hi, np.float64)
    centre, half = (lo + hi) / 2.0, (hi - lo) / 2.0
    m = np.eye(4)
    m[:3, 3] = centre
    if shape == "PLANE":
        normal = int(np.argmin(half))
        axes = [a for a in range(3) if a != normal] + [normal]
        m[:3, :3] = np.eye(3)[:, axes]       # unit z is the thin axis; scale is irrelevant to a plane
        return m
    m[:3, :3] = np.diag(np.maximum(half, 1e-9 * max(half.max(), 1e-30)))
    return m


def fit_empty(size):
    """unit_to_local of an Empty: the unit shape scaled by its display size (a cube's half edge, a
    sphere's or a cylinder's radius)."""
    return np.diag([size, size, size, 1.0]).astype(np.float64)


def placement(index_to_world, shape, kind):
    """(matrix_world, display size) of a new cutter's Empty on a volume (index_to_world, voxel counts
    shape): at the box's centre, its axes along the box's; a plane through the centre with normal k (the
    arrow half the box's longest extent); a box, sphere or cylinder half the box across (its scale)."""
    m = np.asarray(index_to_world, np.float64)
    n = np.asarray(shape, np.float64)
    half = m[:3, :3] * (n / 2.0)                      # the box's half extents, world vectors
    lengths = np.maximum(np.linalg.norm(half, axis=0), 1e-12)
    placed = np.eye(4)
    placed[:3, 3] = (m @ np.append((n - 1.0) / 2.0, 1.0))[:3]
    if kind == "PLANE":
        placed[:3, :3] = half / lengths
        return placed, float(lengths.max())
    placed[:3, :3] = half * 0.5
    return placed, 1.0


def world_to_unit(matrix_world, unit_to_local):
    """The inverse of matrix_world @ unit_to_local, or None where it is singular (an object scaled to
    nothing), which cuts nothing."""
    m = np.asarray(matrix_world, np.float64) @ np.asarray(unit_to_local, np.float64)
    if not np.all(np.isfinite(m)) or abs(np.linalg.det(m[:3, :3])) < 1e-18:
        return None
    inverse = np.linalg.inv(m)
    return inverse if np.all(np.isfinite(inverse)) else None


def surface_box(cutter, index_to_world, lo, hi):
    """(lo, hi): an index-space box holding the part of a cutter's surface within the index-space box
    [lo, hi] (where its cap can be drawn), or None where none of it lies there. A plane's: the box of
    the polygon it cuts from [lo, hi]; another shape's: its unit cube's box, clipped to [lo, hi]."""
    lo, hi = np.asarray(lo, np.float64)[:3], np.asarray(hi, np.float64)[:3]
    if np.any(lo > hi):
        return None
    index_to_unit = np.asarray(cutter.world_to_unit, np.float64) @ np.asarray(index_to_world, np.float64)
    corners = np.array([[(lo, hi)[(c >> a) & 1][a] for a in range(3)] for c in range(8)])
    if cutter.shape == "PLANE":
        height = corners @ index_to_unit[2, :3] + index_to_unit[2, 3]       # the unit z of each corner
        points = [corners[c] for c in range(8) if height[c] == 0.0]
        for a in range(8):
            for b in range(a + 1, 8):
                if bin(a ^ b).count("1") == 1 and height[a] * height[b] < 0.0:    # an edge it crosses
                    f = height[a] / (height[a] - height[b])
                    points.append(corners[a] + f * (corners[b] - corners[a]))
        if not points:
            return None
        points = np.array(points)
        return np.maximum(points.min(axis=0), lo), np.minimum(points.max(axis=0), hi)
    unit = np.array([[(-1.0, 1.0)[(c >> a) & 1] for a in range(3)] + [1.0] for c in range(8)])
    inside = (unit @ np.linalg.inv(index_to_unit).T)[:, :3]
    first, last = np.maximum(inside.min(axis=0), lo), np.minimum(inside.max(axis=0), hi)
    return None if np.any(first > last) else (first, last)


def _to_unit(cutter, origin, direction):
    m = np.asarray(cutter.world_to_unit, np.float64)
    return origin @ m[:3, :3].T + m[:3, 3], direction @ m[:3, :3].T


def _slab(o, d):
    """The t interval where |o + t d| <= 1 along one axis."""
    with np.errstate(divide="ignore", invalid="ignore"):
        ta, tb = (-1.0 - o) / d, (1.0 - o) / d
    inside = np.abs(o) <= 1.0
    a = np.where(d == 0.0, np.where(inside, -FAR, FAR), np.minimum(ta, tb))
    b = np.where(d == 0.0, np.where(inside, FAR, -FAR), np.maximum(ta, tb))
    return a, b


def _quadratic(qa, qb, qc):
    """The t interval where qa t^2 + 2 qb t + qc <= 0 (qa >= 0): all where qa is 0 and qc <= 0."""
    disc = qb * qb - qa * qc
    root = np.sqrt(np.maximum(disc, 0.0))
    with np.errstate(divide="ignore", invalid="ignore"):
        a, b = (-qb - root) / qa, (-qb + root) / qa
    flat = qa == 0.0
    a = np.where(flat, np.where(qc <= 0.0, -FAR, FAR), np.where(disc < 0.0, FAR, a))
    b = np.where(flat, np.where(qc <= 0.0, FAR, -FAR), np.where(disc < 0.0, -FAR, b))
    return a, b


def spans(cutter, origin, direction):
    """(a, b) arrays of origin's shape less its last axis: each ray's t interval in the cutter's shape
    (before invert), a > b where the ray misses it, +-FAR at an open end."""
    o, d = _to_unit(cutter, np.asarray(origin, np.float64), np.asarray(direction, np.float64))
    if cutter.shape == "PLANE":         # z < 0
        with np.errstate(divide="ignore", invalid="ignore"):
            t0 = -o[..., 2] / d[..., 2]
        below = o[..., 2] < 0.0
        dz = d[..., 2]
        a = np.where(dz > 0.0, -FAR, np.where(dz < 0.0, t0, np.where(below, -FAR, FAR)))
        b = np.where(dz > 0.0, t0, np.where(dz < 0.0, FAR, np.where(below, FAR, -FAR)))
        return a, b
    if cutter.shape == "BOX":
        a, b = np.full(o.shape[:-1], -FAR), np.full(o.shape[:-1], FAR)
        for axis in range(3):
            sa, sb = _slab(o[..., axis], d[..., axis])
            a, b = np.maximum(a, sa), np.minimum(b, sb)
        return a, b
    if cutter.shape == "SPHERE":
        return _quadratic(np.sum(d * d, -1), np.sum(o * d, -1), np.sum(o * o, -1) - 1.0)
    if cutter.shape == "CYLINDER":
        a, b = _quadratic(np.sum(d[..., :2] ** 2, -1), np.sum(o[..., :2] * d[..., :2], -1),
                          np.sum(o[..., :2] ** 2, -1) - 1.0)
        sa, sb = _slab(o[..., 2], d[..., 2])
        return np.maximum(a, sa), np.minimum(b, sb)
    raise ValueError(f"not a cutter shape: {cutter.shape!r}")


def contains(cutter, world):
    """Whether world points (m, 3) lie in the cutter's shape (before invert)."""
    q = np.asarray(world, np.float64) @ np.asarray(cutter.world_to_unit)[:3, :3].T + cutter.world_to_unit[:3, 3]
    if cutter.shape == "PLANE":
        return q[:, 2] < 0.0
    if cutter.shape == "BOX":
        return np.all(np.abs(q) <= 1.0, axis=-1)
    if cutter.shape == "SPHERE":
        return np.sum(q * q, -1) <= 1.0
    return (np.sum(q[:, :2] ** 2, -1) <= 1.0) & (np.abs(q[:, 2]) <= 1.0)


def normal(cutter, world):
    """Unit world normals (m, 3) of the cutter's surface at world points on it (the face of a box or a
    cylinder the point lies nearest)."""
    m = np.asarray(cutter.world_to_unit, np.float64)
    q = np.asarray(world, np.float64) @ m[:3, :3].T + m[:3, 3]
    if cutter.shape == "PLANE":
        n = np.broadcast_to([0.0, 0.0, 1.0], q.shape).copy()
    elif cutter.shape == "SPHERE":
        n = q.copy()
    elif cutter.shape == "BOX":
        axis = np.argmax(np.abs(q), axis=-1)
        n = np.eye(3)[axis] * np.sign(q[np.arange(len(q)), axis])[:, None]
    else:
        radial = np.sqrt(np.sum(q[:, :2] ** 2, -1))
        on_cap = np.abs(q[:, 2]) > radial
        n = np.where(on_cap[:, None], np.eye(3)[2] * np.sign(q[:, 2:3]), q * [1.0, 1.0, 0.0])
    n = n @ m[:3, :3]             # normals go with the inverse transpose of unit -> world
    return n / np.maximum(np.linalg.norm(n, axis=-1, keepdims=True), 1e-30)


def surface_distance(cutter, world):
    """(d, n): the world distance (m,) from world points (m, 3) to the cutter's surface and the surface's
    unit world normal there (consistent clipping, reference/cut_normals.py). In the unit shape's space q:
    a plane's |q_z| over the length of q_z's world gradient (exact); a sphere's ||q| - 1| over |grad |q||
    (exact where it is scaled alike along its axes, to first order where not); a box's nearest face (the
    largest (|q_a| - 1) / |grad q_a|, exact inside and in front of a face); a cylinder's nearer of its
    side and its caps alike."""
    m = np.asarray(cutter.world_to_unit, np.float64)
    rows = m[:3, :3]                                  # row a: q_a's world gradient
    q = np.asarray(world, np.float64) @ rows.T + m[:3, 3]
    lengths = np.linalg.norm(rows, axis=1)

    def radial(v):                                    # |v| - 1 and the world gradient of |v| (v in q's space)
        size = np.linalg.norm(v, axis=-1)
        grad = (v / np.maximum(size, 1e-30)[:, None]) @ rows
        return size - 1.0, grad
    if cutter.shape == "PLANE":
        s = q[:, 2] / lengths[2]
        return np.abs(s), np.broadcast_to(rows[2] / lengths[2], q.shape).copy()
    if cutter.shape == "SPHERE":
        s, grad = radial(q)
        length = np.maximum(np.linalg.norm(grad, axis=-1), 1e-30)
        return np.abs(s) / length, grad / length[:, None]
    if cutter.shape == "BOX":
        faces = (np.abs(q) - 1.0) / lengths
        axis = np.argmax(faces, axis=-1)
        pick = np.arange(len(q))
        return np.abs(faces[pick, axis]), rows[axis] / lengths[axis][:, None]
    s, grad = radial(q * [1.0, 1.0, 0.0])
    length = np.maximum(np.linalg.norm(grad, axis=-1), 1e-30)
    side = s / length
    cap = (np.abs(q[:, 2]) - 1.0) / lengths[2]
    on_cap = cap > side
    n = np.where(on_cap[:, None], rows[2] / lengths[2], grad / length[:, None])
    return np.abs(np.where(on_cap, cap, side)), n


def block_params(cutter):
    """The cutter's row in the shaders' block (frame.cutter_params: gpu_shaders/cutter_shapes.glsl):
    shape, invert, operation (CUT_HIDE or how it makes the inside region), cap (0 none, 1 grey, 2 ramp)."""
    return [SHAPES[cutter.shape], float(cutter.invert), cutter.operation,
            CAPS.index(cutter.cap) if cutter.caps else 0]


def block_rows(cutters, from_space=None):
    """The shaders' block members cutter_matrix (MAX_CUTTERS, 4, 4; each mat4 transposed, std140's
    column-major) and cutter_params of the first MAX_CUTTERS cutters: their matrices map world points
    to the unit shape, or points of from_space (a 4x4 to world: the illumination pass's index space)."""
    matrices = np.zeros((MAX_CUTTERS, 4, 4))
    params = np.zeros((MAX_CUTTERS, 4))
    for i, c in enumerate(tuple(cutters)[:MAX_CUTTERS]):
        to_unit = np.asarray(c.world_to_unit, np.float64)
        matrices[i] = (to_unit if from_space is None else to_unit @ np.asarray(from_space, np.float64)).T
        params[i] = block_params(c)
    return matrices, params


def _fold(force, cutter, within):
    """The INSIDE cutter's say on the region (force: -1 none, 0 outside, 1 inside) where `within` is its
    membership (invert applied); a HIDE cutter says nothing. The operations apply in list order."""
    if cutter.action != "INSIDE":
        return force
    if cutter.combine == "UNION":
        return np.where(within, 1, force)
    if cutter.combine == "INTERSECT":
        return np.where(within, force, 0)
    return np.where(within, 0, force)


def hidden(cutters, world):
    """Whether world points (m, 3) are cut away: in a HIDE cutter's shape, or outside it where inverted."""
    out = np.zeros(len(world), bool)
    for c in tuple(cutters)[:MAX_CUTTERS]:
        if c.action == "HIDE":
            out |= contains(c, world) != c.invert
    return out


def force_at(cutters, world):
    """The INSIDE cutters' say on the region of world points (m, 3): -1 none, 0 outside, 1 inside."""
    force = np.full(len(world), -1)
    for c in tuple(cutters)[:MAX_CUTTERS]:
        force = _fold(force, c, contains(c, world) != c.invert)
    return force


def combine(base_inside, force):
    """The inside region where the INSIDE cutters force it (force 0 outside, 1 inside), else the
    envelope's (-1)."""
    return np.where(force < 0, base_inside, force == 1)


class RayCuts:
    """The cutters along a set of rays (origin, direction: (..., 3) world), as the march sees them:
    the first MAX_CUTTERS, each ray's interval in each shape."""

    def __init__(self, cutters, origin, direction):
        self.cutters = tuple(cutters)[:MAX_CUTTERS]
        self.spans = [spans(c, origin, direction) for c in self.cutters]
        shape = np.asarray(origin).shape[:-1]
        self.lo, self.hi = np.full(shape, -np.inf), np.full(shape, np.inf)
        self.lo_by = np.full(shape, -1)        # the cutter whose kept part starts at lo
        for i, (c, (a, b)) in enumerate(zip(self.cutters, self.spans)):
            if c.action != "HIDE" or c.makes_holes:
                continue
            if c.invert:                        # keeps [a, b)
                start, end = a, b
            else:                               # keeps what is not in [a, b): a half-line, or all
                start = np.where(a > b, -np.inf, np.where(a <= -FAR, b, -np.inf))
                end = np.where(a > b, np.inf, np.where(a <= -FAR, np.inf, a))
            self.lo_by = np.where(start > self.lo, i, self.lo_by)
            self.lo, self.hi = np.maximum(self.lo, start), np.minimum(self.hi, end)

    def kept(self, rows, t):
        """Whether the samples at t on the rays of rows are kept by every HIDE cutter."""
        keep = (t >= self.lo[rows]) & (t <= self.hi[rows])
        for c, (a, b) in zip(self.cutters, self.spans):
            if c.makes_holes:
                keep &= ~((a[rows] <= t) & (t < b[rows]))
        return keep

    def force(self, rows, t):
        """The INSIDE cutters' say on the region at t on the rays of rows: -1 none, 0 outside, 1 inside
        (the last cutter in order that decides wins: the operations applied one after the other)."""
        force = np.full(np.shape(t), -1)
        for c, (a, b) in zip(self.cutters, self.spans):
            force = _fold(force, c, ((a[rows] <= t) & (t < b[rows])) != c.invert)
        return force

    def cap_candidates(self, t_enter, t_exit):
        """(t, cutter) arrays (..., n), t ascending and inf where none: where the kept part of each ray
        begins on a capping cutter's surface within [t_enter, t_exit] (the interval's start, a hole's
        far end); a cap is drawn at the first whose value is visible."""
        ts, by = [], []
        for i, (c, (a, b)) in enumerate(zip(self.cutters, self.spans)):
            if not c.caps:
                continue
            if c.makes_holes:
                ts.append(np.where(a <= b, b, np.inf))
            else:
                ts.append(np.where(self.lo_by == i, self.lo, np.inf))
            by.append(np.full(t_enter.shape, i))
        if not ts:
            return np.full(t_enter.shape + (1,), np.inf), np.full(t_enter.shape + (1,), -1)
        t, by = np.stack(ts, -1), np.stack(by, -1)
        rows = np.nonzero(np.ones(t_enter.shape, bool))
        valid = (t >= t_enter[..., None]) & (t <= t_exit[..., None])
        for n in range(t.shape[-1]):        # on a cut face that another cutter hides: none
            column = t[..., n]
            valid[..., n] &= self.kept(rows, column[rows]).reshape(column.shape) | ~np.isfinite(column)
        t = np.where(valid, t, np.inf)
        order = np.argsort(t, axis=-1)
        return np.take_along_axis(t, order, -1), np.take_along_axis(by, order, -1)
