"""Numpy MIDA ray marcher that samples exactly where the GLSL shader samples.

Conventions shared with gpu_shaders/mida_raymarch.frag:
- pixels are addressed bottom-up (row 0 at the bottom, as in OpenGL and Blender's render passes);
- the ray of pixel (x, y) goes through NDC ((x + 0.5) / W * 2 - 1, ...) from the near to the far plane;
- the volume occupies the voxel-cell box [-0.5, n - 0.5] in index space, voxel centres at integers;
- samples at t = t_enter + (k + jitter) * step, t in world units from the near plane;
- trilinear interpolation with clamp-to-edge.
"""

from dataclasses import dataclass

import numpy as np

from . import modes
from . import slices as slice_planes
from . import cutters as cutter_twin, ramp
from . import cut_normals
from .. import modes as registry
from . import labels as smooth_labels
from ..modes import finish_order
from ..constants import BISECTION_STEPS, FAR_DEPTH, OPAQUE_ENOUGH  # noqa: F401 (FAR_DEPTH: users' name)
# the runtime's sampling helpers, which the reference samples with (and its users import from here)
from ..volume.sampling import box_interval, field_search_step, trilinear  # noqa: F401


def pcg_hash(v):
    """PCG hash on uint32 arrays (Jarzynski and Olano 2020), as in the shader."""
    v = np.asarray(v, dtype=np.uint32)
    with np.errstate(over="ignore"):
        state = v * np.uint32(747796405) + np.uint32(2891336453)
        word = ((state >> ((state >> np.uint32(28)) + np.uint32(4))) ^ state) * np.uint32(277803737)
        return (word >> np.uint32(22)) ^ word


def jitter(px, py, frame, sample=0):
    """Per-pixel ray start offset in [0, 1) of a frame and a sample index of its accumulation
    (the shader's pixel_jitter): sample 0 is the frame's own offset."""
    with np.errstate(over="ignore"):
        seed = np.uint32(frame & 0xFFFFFFFF) ^ (np.uint32(sample) * np.uint32(2654435769))
        h = pcg_hash(np.asarray(px, np.uint32) + pcg_hash(np.asarray(py, np.uint32) + pcg_hash(seed)))
    return (h >> np.uint32(8)).astype(np.float64) / float(1 << 24)


def pixel_rays(ndc_to_world, full_size, rect):
    """World-space origin (near plane), unit direction and length to the far plane, per pixel of rect."""
    x0, y0, w, h = rect
    fw, fh = full_size
    px, py = np.meshgrid(np.arange(w) + x0, np.arange(h) + y0)
    ndc = np.stack([(px + 0.5) / fw * 2 - 1, (py + 0.5) / fh * 2 - 1], axis=-1)

    def unproject(z):
        p = np.concatenate([ndc, np.full(ndc.shape[:-1] + (1,), z), np.ones(ndc.shape[:-1] + (1,))], -1)
        q = p @ ndc_to_world.T
        return q[..., :3] / q[..., 3:]

    near, far = unproject(-1.0), unproject(1.0)
    seg = far - near
    length = np.linalg.norm(seg, axis=-1)
    return near, seg / length[..., None], length, px, py


def envelope_crossings(field_at, threshold, o_i, d_i, t_enter, t_exit, h):
    """The envelope along rays (m of them): whether each ray starts inside, and its surface
    crossings, sorted, in a (m, c) array padded with inf.

    Classification is a function of the ray alone: the field is tested at t_enter + j h
    (j = 0, 1, ... up to the first point past t_exit); where two neighbouring points lie on
    different sides of the threshold, the crossing is refined by BISECTION_STEPS bisection
    steps on the same field. A sample at t is inside when the start is inside and an even number
    of crossings lies before t (t <= crossing counts as before the crossing), so the surface
    and the classification boundary coincide. Crossings past t_exit are dropped."""
    m = len(t_enter)
    if m == 0:
        return np.zeros(0, bool), np.full((0, 1), np.inf)
    points = np.floor(np.maximum(t_exit - t_enter, 0.0) / h).astype(np.int64) + 2   # j = 0 .. J
    j = np.arange(int(points.max()))
    valid = j[None, :] < points[:, None]
    T = t_enter[:, None] + j[None, :] * h
    P = o_i[:, None, :] + T[..., None] * d_i[:, None, :]
    G = np.zeros(T.shape, bool)
    G[valid] = field_at(P[valid]) > threshold
    change = valid[:, 1:] & (G[:, 1:] != G[:, :-1])
    ray, seg = np.nonzero(change)
    ta, tb = T[ray, seg], T[ray, seg + 1]
    start_in = G[ray, seg]
    o_c, d_c = o_i[ray], d_i[ray]
    for _ in range(BISECTION_STEPS):
        tm = 0.5 * (ta + tb)
        same = (field_at(o_c + tm[:, None] * d_c) > threshold) == start_in
        ta = np.where(same, tm, ta)
        tb = np.where(same, tb, tm)
    ts = 0.5 * (ta + tb)
    keep = ts <= t_exit[ray]
    ray, ts = ray[keep], ts[keep]
    counts = np.bincount(ray, minlength=m)
    out = np.full((m, max(int(counts.max(initial=0)), 1)), np.inf)
    slot = np.arange(len(ray)) - np.repeat(np.cumsum(counts) - counts, counts)
    out[ray, slot] = ts                                    # ray-major, ascending t within a ray
    return G[:, 0], out


@dataclass
class EnvelopeInput:
    """The 3D envelope as the reference sees it: the baked field (brush preview included)."""
    field: np.ndarray                 # (fi, fj, fk) field texels covering the volume box
    threshold: float
    color: tuple = (0.35, 0.7, 1.0)
    opacity: float = 0.0              # surface opacity


@dataclass
class ScreenInput:
    """The 2D screen envelope: strokes (u, v, radius, signed strength) in the camera frame."""
    strokes: np.ndarray
    threshold: float
    camera_view_proj: np.ndarray
    aspect: float
    color: tuple = (0.35, 0.7, 1.0)
    opacity: float = 0.25


@dataclass
class MeshInput:
    """Scene meshes as the march sees them, per pixel: the opaque hit and transparent layers."""
    opaque_t: np.ndarray              # (h, w) ray parameter of the opaque hit, inf where none
    opaque_rgba: np.ndarray           # (h, w, 4) premultiplied, alpha 1 where hit
    layers: list                      # [(t (h, w) inf where none, rgba (h, w, 4) premultiplied)], front first


def screen_field(strokes, uv, aspect):
    value = np.zeros(uv.shape[:-1])
    for u, v, radius, strength in strokes:
        d2 = (uv - (u, v)) * (aspect, 1.0)
        d = 1.0 - np.sum(d2 * d2, axis=-1) / (radius * radius)
        value += np.where(d > 0, strength * d ** 3, 0.0)
    return value


def screen_values(screen, origin, direction):
    """Screen field minus threshold per pixel (positive inside the 2D envelope)."""
    point = origin + direction
    clip = np.concatenate([point, np.ones(point.shape[:-1] + (1,))], -1) @ np.asarray(screen.camera_view_proj).T
    uv = clip[..., :2] / clip[..., 3:] * 0.5 + 0.5
    return screen_field(screen.strokes, uv, screen.aspect) - screen.threshold


def _field_lookup(envelope, n):
    """field(p) for index-space positions p (m, 3): trilinear on the field texels."""
    f = np.array(envelope.field.shape, np.float64)
    grid = envelope.field.astype(np.float64)
    return lambda p: trilinear(grid, (p + 0.5) * f / n - 0.5)


@dataclass
class Rays:
    """The rays of a rect's pixels (the shader's Ray), with their sample grid's jitter."""
    origin: np.ndarray                # (h, w, 3) world, on the near plane
    direction: np.ndarray             # (h, w, 3) world, unit length
    o_i: np.ndarray                   # the rays in index space (t in world units)
    d_i: np.ndarray
    t_enter: np.ndarray               # (h, w) the voxel box, within the near and far planes
    t_exit: np.ndarray                # and the opaque meshes
    jitter: np.ndarray
    index_to_world: np.ndarray
    world_to_index: np.ndarray
    view_z: np.ndarray                # view-space z of a world point p is view_z . (p, 1)

    def depth(self, rows, t):
        """View depth of the points at t on the rays of rows."""
        world = self.origin[rows] + t[:, None] * self.direction[rows]
        return -(world @ self.view_z[:3] + self.view_z[3])


def _rays(n, index_to_world, view, proj, full_size, rect, meshes, use_jitter, frame, sample=0):
    ndc_to_world = np.linalg.inv(np.asarray(proj) @ np.asarray(view))
    world_to_index = np.linalg.inv(np.asarray(index_to_world))
    origin, direction, seg_len, px, py = pixel_rays(ndc_to_world, full_size, rect)
    o_i = origin @ world_to_index[:3, :3].T + world_to_index[:3, 3]
    d_i = direction @ world_to_index[:3, :3].T
    t_enter, t_exit = box_interval(o_i, d_i, -0.5, n - 0.5)
    t_enter = np.maximum(t_enter, 0.0)
    t_exit = np.minimum(t_exit, seg_len)
    if meshes is not None:
        t_exit = np.minimum(t_exit, meshes.opaque_t)
    jit = jitter(px, py, frame, sample) if use_jitter else np.zeros(px.shape)
    return Rays(origin, direction, o_i, d_i, t_enter, t_exit, jit, np.asarray(index_to_world), world_to_index,
                np.asarray(view)[2])


@dataclass
class Composite:
    """What the rays have gathered, per pixel (the shader's Composite): premultiplied colour and
    opacity and the first visible depth, carried across regions; and the state of each mode in use
    (states[name], its twin's init), as the shader's acc.<name>."""
    C: np.ndarray
    A: np.ndarray
    depth: np.ndarray
    states: dict

    @classmethod
    def empty(cls, shape, twins=()):
        """Nothing gathered; the states of the twins (name: module) that keep one."""
        return cls(np.zeros(shape + (3,)), np.zeros(shape), np.full(shape, FAR_DEPTH),
                   {name: twin.init(shape) for name, twin in dict(twins).items() if hasattr(twin, "init")})

    def composite_sample(self, rows, c, a):
        """Samples of colour c (m, 3) and opacity a (m,) composited front to back on the rays of rows."""
        A = self.A[rows]
        self.C[rows] = self.C[rows] + ((1 - A) * a)[:, None] * c
        self.A[rows] = A + (1 - A) * a

    def blend_under(self, rows, rgba, depth):
        """Premultiplied rgba (m, 4) under what the rays of rows gathered, at view depth."""
        A = self.A[rows]
        self.C[rows] = self.C[rows] + (1 - A)[:, None] * rgba[:, :3]
        self.A[rows] = A + (1 - A) * rgba[:, 3]
        self.depth[rows] = np.where((self.depth[rows] == FAR_DEPTH) & (rgba[:, 3] > 0), depth, self.depth[rows])


@dataclass
class Samples:
    """The samples a mode's accumulate gets (the shader's Sample), one row per sample."""
    p: np.ndarray                     # (m, 3) index-space positions
    dp: np.ndarray                    # (m, 3) index-space step: the previous grid point is p - dp
    t: np.ndarray                     # (m,) ray parameters
    step: float                       # world units
    exponent: float                   # step / smallest voxel edge
    direction: np.ndarray             # (m, 3) the rays' world directions
    values: np.ndarray                # the volume (for gradients and bisection)
    world_to_index: np.ndarray
    rays: object                      # Rays, and the pixels of the samples
    rows: tuple
    lights: tuple = ()                # the scene's lights (reference.style.Light)
    cuts: object = None               # cut_normals.CutGeometry whose normals the shading takes near a cut, or None

    def take(self, sel):
        return Samples(self.p[sel], self.dp[sel], self.t[sel], self.step, self.exponent, self.direction[sel],
                       self.values, self.world_to_index, self.rays, (self.rows[0][sel], self.rows[1][sel]),
                       self.lights, self.cuts)

    def world_position(self, t=None):
        t = self.t if t is None else t
        return self.rays.origin[self.rows] + t[:, None] * self.direction

    def depth(self, t):
        """View depth of the points at ray parameters t of the samples' rays."""
        return self.rays.depth(self.rows, t)


def label_lookup(labels):
    """label(p) for index-space positions p (m, 3): the mask at the nearest voxel (clamped), > 0.5,
    as the illumination volume's medium reads it (illumination_extinction.comp; the march's region is
    the smooth one, reference/labels.py union_lookup)."""
    mask = np.asarray(labels, np.float64)
    top = np.array(mask.shape) - 1

    def label_at(p):
        v = np.floor(np.clip(p, 0.0, top) + 0.5).astype(np.int64)
        return mask[v[:, 0], v[:, 1], v[:, 2]] > 0.5
    return label_at


class Regions:
    """Which region (outside, inside the envelopes) each sample lies in. With the 3D envelope's
    surface drawn (opacity > 0), the regions are the ray's segments between the crossings of
    envelope_crossings; without it, each sample is classified by the field at its position. With
    labels (label_at, in place of the envelope), a sample is inside where the label mask is set."""

    def __init__(self, rays, alive, in_screen, envelope, field_at, volume_shape, step, label_at=None):
        self.in_screen, self.envelope, self.field_at, self.label_at = in_screen, envelope, field_at, label_at
        self.per_sample = field_at is not None and envelope.opacity <= 0.0
        self.start_in = in_screen.copy()
        self.crossings = np.full(in_screen.shape + (1,), np.inf)     # sorted, padded with inf
        if field_at is not None and not self.per_sample:
            rows = alive & ~in_screen
            h = field_search_step(rays.index_to_world, volume_shape, envelope.field.shape, step)
            g0, ts = envelope_crossings(field_at, envelope.threshold, rays.o_i[rows], rays.d_i[rows],
                                        rays.t_enter[rows], rays.t_exit[rows], h)
            self.start_in[rows] = g0
            self.crossings = np.full(in_screen.shape + (ts.shape[1],), np.inf)
            self.crossings[rows] = ts

    def point_inside(self, rows, p):
        """Whether points p on the rays of rows lie in the inside region by their own lookup (the shader's
        region_inside_at, the crossings aside): the 2D envelope's, the labels' or the field's."""
        inside = self.in_screen[rows].copy()
        if self.label_at is not None:
            inside |= self.label_at(p)
        elif self.field_at is not None:
            inside |= self.field_at(p) > self.envelope.threshold
        return inside

    def inside(self, rows, p, t):
        """Whether the samples at index positions p, ray parameters t, of rows are inside."""
        if self.label_at is not None:
            return self.in_screen[rows] | self.label_at(p)
        if self.per_sample:
            return self.in_screen[rows] | (self.field_at(p) > self.envelope.threshold)
        passed = np.sum(self.crossings[rows] < t[:, None], axis=-1)
        return self.start_in[rows] ^ (passed % 2 == 1)


class Events:
    """The surface crossings, transparent mesh layers and slices (reference/slices.py) along the rays,
    blended in t order."""

    def __init__(self, acc, rays, regions, envelope, meshes, volume_shape, slices=(), values=None):
        self.acc, self.rays, self.regions, self.envelope = acc, rays, regions, envelope
        shape = rays.t_enter.shape
        self.shape = shape
        self.layer_t = [l[0] for l in meshes.layers] if meshes is not None else []
        self.layer_rgba = [l[1] for l in meshes.layers] if meshes is not None else []
        self.next_layer = np.zeros(shape, int)
        self.next_surface = np.zeros(shape, int)
        self.terminated = np.zeros(shape, bool)     # rays stopped early draw no crossing after it
        self.n = np.array(volume_shape, np.float64)
        self.cuts = None                            # cutters.RayCuts: no surface where they hide the volume
        self.cut_lo = self.cut_hi = None            # the cutting slices' interval (slices.cut_interval): nor outside it
        self.cap_t = np.full(shape, np.inf)         # a cutter's cap (cap_events), which ends the ray
        self.cap_rgb = np.zeros(shape + (3,))
        self.slices, self.values = list(slices), values
        self.slice_t = np.stack([slice_planes.hits(s, rays) for s in self.slices]) if self.slices else None

    def next_slice(self):
        """(h, w) the t of each ray's nearest slice left (inf: none, or the ray stopped), and its number
        (the lower first where two meet at one t)."""
        if self.slice_t is None:
            return np.full(self.shape, np.inf), np.zeros(self.shape, int)
        number = np.argmin(self.slice_t, axis=0)
        t = np.take_along_axis(self.slice_t, number[None], 0)[0]
        return np.where(self.terminated, np.inf, t), number

    def blend_slice(self, rows, number):
        """The slices the rays of rows reach (number: each one's), under what is in front; a ray stops at
        an opaque one."""
        t = self.slice_t[number, rows[0], rows[1]]
        p = self.rays.o_i[rows] + t[:, None] * self.rays.d_i[rows]
        rgba = np.zeros((len(t), 4))
        for i, s in enumerate(self.slices):
            sel = number == i
            rgba[sel] = slice_planes.colour(s, self.values, p[sel])
        self.acc.blend_under(rows, rgba, self.rays.depth(rows, t))
        self.slice_t[number, rows[0], rows[1]] = np.inf
        opaque = rgba[:, 3] >= 1.0
        self.terminated[rows[0][opaque], rows[1][opaque]] = True

    def blend_layer(self, rows):
        i = self.next_layer[rows]
        lc = np.stack(self.layer_rgba)[i, rows[0], rows[1]] if len(rows[0]) else np.zeros((0, 4))
        lt = np.stack(self.layer_t)[i, rows[0], rows[1]]
        self.acc.blend_under(rows, lc, self.rays.depth(rows, lt))
        self.next_layer[rows] += 1

    def draw_surface(self, rows):
        """The envelope surface at the rays' next crossing, shaded by the field gradient."""
        crossings, env, rays, acc = self.regions.crossings, self.envelope, self.rays, self.acc
        ts = crossings[rows + (self.next_surface[rows],)]
        self.next_surface[rows] += 1
        alpha = env.opacity
        if alpha <= 0.0:
            return
        keep = np.ones(len(ts), bool)
        if self.cut_lo is not None:
            keep &= (ts >= self.cut_lo[rows]) & (ts <= self.cut_hi[rows])
        if self.cuts is not None:
            keep &= self.cuts.kept(rows, ts)
        rows, ts = (rows[0][keep], rows[1][keep]), ts[keep]
        ps = rays.o_i[rows] + ts[:, None] * rays.d_i[rows]
        h = self.n / np.array(env.field.shape, np.float64)
        # forward differences over one field texel from the surface point, where the field is
        # the threshold
        field_at = self.regions.field_at
        grad = np.stack([(field_at(ps + e * h[a]) - env.threshold) / h[a] for a, e in enumerate(np.eye(3))], -1)
        normal = grad @ rays.world_to_index[:3, :3]
        normal /= np.maximum(np.linalg.norm(normal, axis=-1, keepdims=True), 1e-30)
        shade = 0.25 + 0.75 * np.abs(np.sum(normal * rays.direction[rows], axis=-1))
        c_s = np.asarray(env.color)[None, :] * shade[:, None]
        acc.composite_sample(rows, c_s, alpha)
        acc.depth[rows] = np.where(acc.depth[rows] == FAR_DEPTH, rays.depth(rows, ts), acc.depth[rows])

    def draw_cap(self, rows):
        """The cutters' caps on the rays of rows: opaque, the ray ends."""
        self.acc.composite_sample(rows, self.cap_rgb[rows], np.ones(len(rows[0])))
        self.acc.depth[rows] = np.where(self.acc.depth[rows] == FAR_DEPTH, self.rays.depth(rows, self.cap_t[rows]),
                                        self.acc.depth[rows])
        self.cap_t[rows] = np.inf
        self.terminated[rows] = True

    def run(self, before, mask, layers_before=None):
        """In t order, the surface crossings (not after early termination) in front of before and
        the transparent layers in front of layers_before (default: before), on the rays of mask;
        a crossing first where they tie."""
        layers_before = before if layers_before is None else layers_before
        crossings, shape = self.regions.crossings, self.shape
        while True:
            s_t = np.take_along_axis(crossings, np.minimum(self.next_surface, crossings.shape[-1] - 1)[..., None],
                                     -1)[..., 0]
            s_t = np.where((self.next_surface < crossings.shape[-1]) & ~self.terminated, s_t, np.inf)
            if self.layer_t:
                l_t = np.stack(self.layer_t + [np.full(shape, np.inf)])
                l_t = np.take_along_axis(l_t, self.next_layer[None], 0)[0]
            else:
                l_t = np.full(shape, np.inf)
            s_ok, l_ok = s_t < before, l_t < layers_before
            c_t, number = self.next_slice()
            c_ok = c_t < before
            cap_t = np.where(self.terminated, np.inf, self.cap_t)
            cap_ok = cap_t < before
            take = mask & (s_ok | l_ok | c_ok | cap_ok)
            if not take.any():
                return
            # a cutter's cap goes first where it meets a crossing, layer or slice at one t (the shader's order)
            cap = take & cap_ok & (cap_t <= np.where(s_ok, s_t, np.inf)) & (cap_t <= np.where(l_ok, l_t, np.inf)) \
                & (cap_t <= np.where(c_ok, c_t, np.inf))
            if cap.any():
                self.draw_cap(np.nonzero(cap))
                take &= ~cap
            # a slice goes after a crossing or layer it ties with (the shader's order)
            slice_first = take & c_ok & (c_t < np.where(s_ok, s_t, np.inf)) & (c_t < np.where(l_ok, l_t, np.inf))
            if slice_first.any():
                rows = np.nonzero(slice_first)
                self.blend_slice(rows, number[rows])
                take &= ~slice_first
            surface = take & s_ok & ((s_t <= l_t) | ~l_ok)
            if surface.any():
                self.draw_surface(np.nonzero(surface))
            layer = take & ~surface
            if layer.any():
                self.blend_layer(np.nonzero(layer))


def cap_events(cuts, rays, regions, styles, values, data_range, cut_lo, cut_hi):
    """Each ray's cap ((h, w) t, inf where none; (h, w, 3) colour): at the first of the cutters' cap
    candidates (cutters.RayCuts.cap_candidates) in the part of the ray the cutting slices leave
    (cut_lo, cut_hi: a cap on their camera side is cut away with the volume) where it is drawn:
    greyscale over the cutter's window
    where the value is at or above its low end, or the region style's ramp where the style sees it (a
    region whose mode traces the ray sees none in the march); shaded 0.25 + 0.75 |n . d|."""
    cand_t, cand_by = cuts.cap_candidates(np.maximum(rays.t_enter, cut_lo), np.minimum(rays.t_exit, cut_hi))
    shape = rays.t_enter.shape
    cap_t, cap_rgb = np.full(shape, np.inf), np.zeros(shape + (3,))
    for n in range(cand_t.shape[-1]):
        rows = np.nonzero(~np.isfinite(cap_t) & np.isfinite(cand_t[..., n]))
        if not len(rows[0]):
            continue
        ti, by = cand_t[..., n][rows], cand_by[..., n][rows]
        p = rays.o_i[rows] + ti[:, None] * rays.d_i[rows]
        world = rays.origin[rows] + ti[:, None] * rays.direction[rows]
        inside = cutter_twin.combine(regions.point_inside(rows, p), cuts.force(rows, ti))
        v = trilinear(values, p)
        visible, rgb = np.zeros(len(ti), bool), np.zeros((len(ti), 3))
        for region, style in enumerate(styles):
            sel = inside == bool(region)
            mode = registry.of_style(style)
            seen = np.zeros(len(v), bool)
            if not mode.traces_ray:
                twin = modes.get(style.mode)
                seen[sel] = twin.visible(twin.style(style, data_range), v[sel])
            table = mode.lut(style) if mode.lut is not None else None
            for i, c in enumerate(cuts.cutters):
                of = sel & (by == i)
                if c.cap == "RAMP" and table is not None:
                    packed = mode.pack(style, data_range)["range"]
                    rgb[of] = ramp.at(np.asarray(table, np.float64), (v[of] - packed[0]) * packed[2])[:, :3]
                    visible[of] = seen[of]
                else:
                    visible[of] = v[of] >= c.cap_low
                    width = c.cap_high - c.cap_low
                    rgb[of] = np.clip((v[of] - c.cap_low) / width if width > 0 else 0.0, 0.0, 1.0)[:, None]
        for i, c in enumerate(cuts.cutters):
            of = by == i
            if of.any():
                n_dot = np.sum(cutter_twin.normal(c, world[of]) * rays.direction[rows][of], -1)
                rgb[of] *= (0.25 + 0.75 * np.abs(n_dot))[:, None]
        drawn = (rows[0][visible], rows[1][visible])
        cap_t[drawn], cap_rgb[drawn] = ti[visible], rgb[visible]
    return cap_t, cap_rgb


def render_volume(values, index_to_world, style, data_range, view, proj, full_size, rect=None,
                  step=None, sample_rate=1.0, use_jitter=False, frame=0, inside=None, envelope=None,
                  screen=None, meshes=None, lights=(), labels=None, samples=1, slices=(), cutters=(),
                  consistent_normals=True):
    """Premultiplied RGBA (h, w, 4) and view depth (h, w) of one volume, no background: the mean
    of samples jittered frames (sample indices 0 .. samples - 1; RGBA averaged, the depth sample
    0's, as engine/progressive.py SampleMean). The arguments are render_sample's."""
    frames = [render_sample(values, index_to_world, style, data_range, view, proj, full_size, rect, step,
                            sample_rate, use_jitter, frame, inside, envelope, screen, meshes, lights, labels,
                            sample, slices=slices, cutters=cutters, consistent_normals=consistent_normals)
              for sample in range(max(1, samples) if use_jitter else 1)]
    return np.mean([rgba for rgba, _ in frames], axis=0), frames[0][1]


def render_sample(values, index_to_world, style, data_range, view, proj, full_size, rect=None,
                  step=None, sample_rate=1.0, use_jitter=False, frame=0, inside=None, envelope=None,
                  screen=None, meshes=None, lights=(), labels=None, sample=0, slices=(), cutters=(),
                  consistent_normals=True):
    """Premultiplied RGBA (h, w, 4) and view depth (h, w) of one volume, no background.

    style is the outside style, inside the inside style (default: the same); each draws its
    samples with its mode (reference/modes/). With an envelope, each sample uses the style of the
    region it lies in (Regions), and its surface, drawn when its opacity > 0, is composited at
    each crossing (Events). step defaults to the smallest world-space voxel edge divided by
    sample_rate; the opacity exponent step / voxel_edge then equals 1 / sample_rate. lights: the
    scene's lights (reference.style.Light) for styles lit by them. labels: a mask of the volume's
    shape (the union of the shown labels), the inside region in place of the envelope: a sample is
    inside where the mask's trilinear interpolation exceeds 0.5 (reference/labels.py union_lookup). slices: the volume's slice
    planes (reference/slices.py SliceInput), blended at their depth; the cutting ones leave only the
    samples behind their planes (slices.cut_interval); a ray ends at an opaque one. cutters: the
    volume's (reference.cutters.Cutter): the samples they hide are skipped, the region is reshaped
    where they say, the envelope's surface is not drawn where they hide it, and a ray whose kept part
    begins on a capping cutter's face with a visible value ends in the cap (cap_events).
    consistent_normals: the envelopes' surfaces shade the samples next to them with their own normals
    (reference/cut_normals.py), as the cutters' surfaces do where their cut_normal says.
    """
    if labels is not None and envelope is not None:
        raise ValueError("the inside region is the labels or the envelope, not both")
    rect = rect or (0, 0, full_size[0], full_size[1])
    inside = inside or style
    values = np.asarray(values, dtype=np.float64)
    voxel_edge = float(np.linalg.norm(np.asarray(index_to_world)[:3, :3], axis=0).min())
    if step is None:
        step = voxel_edge / sample_rate
    exponent = step / voxel_edge
    n = np.array(values.shape, dtype=np.float64)
    rays = _rays(n, index_to_world, view, proj, full_size, rect, meshes, use_jitter, frame, sample)
    shape = rays.t_enter.shape
    in_screen = np.zeros(shape, bool)
    if screen is not None and len(screen.strokes):
        in_screen = screen_values(screen, rays.origin, rays.direction) > 0
    field_at = _field_lookup(envelope, n) if envelope is not None else None
    cuts_near = cut_normals.geometry(index_to_world, style, inside, consistent_normals, field_at,
                                     envelope.threshold if envelope is not None else 0.0,
                                     n / np.array(envelope.field.shape) if envelope is not None else None,
                                     screen, cutters)

    # each region: its mode's name and twin, and the style as that mode reads it
    drawn = [(s.mode, twin, twin.style(s, data_range)) for twin, s in ((modes.get(s.mode), s) for s in (style, inside))]
    acc = Composite.empty(shape, {name: twin for name, twin, _ in drawn})
    stops = [twin.stops_on_opacity(s) for _, twin, s in drawn]
    alive = rays.t_enter < rays.t_exit
    label_at = smooth_labels.union_lookup(labels) if labels is not None else None
    regions = Regions(rays, alive, in_screen, envelope, field_at, values.shape, step, label_at)
    events = Events(acc, rays, regions, envelope, meshes, values.shape, slices, values)
    cut_lo, cut_hi = slice_planes.cut_interval(slices, rays, view, proj)
    events.cut_lo, events.cut_hi = np.broadcast_to(cut_lo, shape), np.broadcast_to(cut_hi, shape)
    cuts = cutter_twin.RayCuts(cutters, rays.origin, rays.direction) if cutters else None
    if cuts is not None:
        events.cuts = cuts
        events.cap_t, events.cap_rgb = cap_events(cuts, rays, regions, (style, inside), values, data_range,
                                                    cut_lo, cut_hi)

    k = 0
    while alive.any():
        t = rays.t_enter + (k + rays.jitter) * step
        alive &= t <= rays.t_exit
        if not alive.any():
            break
        events.run(t, alive)
        alive &= ~events.terminated          # an opaque slice in front of t
        rows = np.nonzero(alive & (t >= cut_lo) & (t <= cut_hi))
        if cuts is not None:                # the samples the cutters hide are skipped
            keep = cuts.kept(rows, t[rows])
            rows = (rows[0][keep], rows[1][keep])
        ti = t[rows]
        p = rays.o_i[rows] + ti[:, None] * rays.d_i[rows]
        is_in = regions.inside(rows, p, ti)
        if cuts is not None:
            is_in = cutter_twin.combine(is_in, cuts.force(rows, ti))
        v = trilinear(values, p)
        samples = Samples(p, step * rays.d_i[rows], ti, step, exponent, rays.direction[rows], values,
                          rays.world_to_index, rays, rows, tuple(lights), cuts_near)
        a = np.zeros(len(ti))
        for region, (name, twin, s) in enumerate(drawn):
            sel = np.flatnonzero(is_in == bool(region))
            sel = sel[twin.visible(s, v[sel])]
            a[sel] = twin.accumulate(acc, acc.states.get(name), (rows[0][sel], rows[1][sel]), s, v[sel],
                                     samples.take(sel))
        first = (a > 0) & (acc.depth[rows] == FAR_DEPTH)
        acc.depth[rows] = np.where(first, rays.depth(rows, ti), acc.depth[rows])
        # opaque, and each region's mode stops on opacity alone or its state has settled (the shader's
        # regions_settled)
        done = acc.A[rows] >= OPAQUE_ENOUGH
        for (name, twin, _), stop in zip(drawn, stops):
            if not stop:
                done &= twin.settled(acc.states[name])[rows] if hasattr(twin, "settled") else False
        alive[rows[0][done], rows[1][done]] = False
        events.terminated[rows[0][done], rows[1][done]] = True
        k += 1
    # behind the last sample: the crossings up to t_exit (only those were kept) and the layers
    # in front of t_exit, unless the ray stopped early; then each mode's finish, then the layers left
    events.run(np.full(shape, np.inf), ~events.terminated, rays.t_exit)
    twins = {name: twin for name, twin, _ in drawn}
    for name in finish_order(style.mode, inside.mode):    # the shader's order (the isosurface first)
        if hasattr(twins[name], "finish"):
            twins[name].finish(acc, acc.states.get(name))
    if meshes is not None:
        events.run(np.full(shape, np.inf), np.ones(shape, bool))     # layers behind the volume
        opaque = np.isfinite(meshes.opaque_t)
        acc.C = acc.C + (1 - acc.A)[..., None] * meshes.opaque_rgba[..., :3]
        acc.A = acc.A + (1 - acc.A) * meshes.opaque_rgba[..., 3]
        d = -(np.sum((rays.origin + np.where(opaque, meshes.opaque_t, 0)[..., None] * rays.direction)
                     * rays.view_z[:3], -1) + rays.view_z[3])
        acc.depth = np.where(opaque & (acc.depth == FAR_DEPTH), d, acc.depth)
    return np.concatenate([acc.C, acc.A[..., None]], axis=-1), acc.depth


def screen_overlay(rgba, screen, full_size, rect, view, proj):
    """The 2D envelope's fill drawn over a finished frame (premultiplied)."""
    ndc_to_world = np.linalg.inv(np.asarray(proj) @ np.asarray(view))
    origin, direction, _, _, _ = pixel_rays(ndc_to_world, full_size, rect or (0, 0, *full_size))
    inside = screen_values(screen, origin, direction) > 0
    fill = np.array([*np.asarray(screen.color) * screen.opacity, screen.opacity])
    return np.where(inside[..., None], fill + (1 - screen.opacity) * rgba, rgba)


def over(front_rgba, back_rgba):
    """Premultiplied 'over'."""
    return front_rgba + (1.0 - front_rgba[..., 3:4]) * back_rgba
