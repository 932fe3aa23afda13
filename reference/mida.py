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

from ..gpu_shaders.constants import BISECTION_STEPS, FAR_DEPTH, OPAQUE_ENOUGH  # noqa: F401 (FAR_DEPTH: users' name)


def pcg_hash(v):
    """PCG hash on uint32 arrays (Jarzynski and Olano 2020), as in the shader."""
    v = np.asarray(v, dtype=np.uint32)
    with np.errstate(over="ignore"):
        state = v * np.uint32(747796405) + np.uint32(2891336453)
        word = ((state >> ((state >> np.uint32(28)) + np.uint32(4))) ^ state) * np.uint32(277803737)
        return (word >> np.uint32(22)) ^ word


def jitter(px, py, frame):
    """Per-pixel, per-frame ray start offset in [0, 1)."""
    with np.errstate(over="ignore"):
        h = pcg_hash(np.asarray(px, np.uint32) + pcg_hash(np.asarray(py, np.uint32) + pcg_hash(np.uint32(frame & 0xFFFFFFFF))))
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


def box_interval(origin, direction, lo, hi):
    """Slab test: entry and exit t of rays against the axis-aligned box [lo, hi]."""
    with np.errstate(divide="ignore", invalid="ignore"):
        inv = 1.0 / direction
        t_a = (lo - origin) * inv
        t_b = (hi - origin) * inv
    t_min = np.nan_to_num(np.minimum(t_a, t_b), nan=-np.inf)
    t_max = np.nan_to_num(np.maximum(t_a, t_b), nan=np.inf)
    return t_min.max(axis=-1), t_max.min(axis=-1)


def trilinear(values, p):
    """Sample values[i, j, k] at continuous index positions p (..., 3), clamp to edge."""
    n = np.array(values.shape)
    p = np.clip(p, 0, n - 1)
    base = np.minimum(np.floor(p).astype(np.int64), n - 2 if min(n) > 1 else 0)
    base = np.maximum(base, 0)
    frac = p - base
    out = 0.0
    for di in (0, 1):
        for dj in (0, 1):
            for dk in (0, 1):
                idx = np.minimum(base + (di, dj, dk), n - 1)
                w = ((frac[..., 0] if di else 1 - frac[..., 0])
                     * (frac[..., 1] if dj else 1 - frac[..., 1])
                     * (frac[..., 2] if dk else 1 - frac[..., 2]))
                out = out + w * values[idx[..., 0], idx[..., 1], idx[..., 2]]
    return out


def field_search_step(index_to_world, volume_shape, field_shape, step):
    """World length between the points where the envelope field is tested along a ray: the
    smallest world edge of a field texel, and never less than the volume's sample step."""
    edges = np.linalg.norm(np.asarray(index_to_world, np.float64)[:3, :3], axis=0)
    texel = edges * np.asarray(volume_shape, np.float64) / np.asarray(field_shape, np.float64)
    return max(float(texel.min()), float(step))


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


def render_volume(values, index_to_world, style, data_range, view, proj, full_size, rect=None,
                  step=None, sample_rate=1.0, use_jitter=False, frame=0, inside=None, envelope=None,
                  screen=None, meshes=None):
    """Premultiplied RGBA (h, w, 4) and view depth (h, w) of one volume, no background.

    style is the outside style, inside the inside style (default: the same). With an
    envelope, each sample uses the style of the region it lies in. With its surface drawn
    (opacity > 0), the regions are the ray's segments between the crossings of
    envelope_crossings, and the surface is composited at each crossing with its colour, shaded
    by the field gradient; without it, each sample is classified by the field at its position.
    step defaults to the smallest world-space voxel edge divided by sample_rate;
    the opacity exponent step / voxel_edge then equals 1 / sample_rate.
    """
    rect = rect or (0, 0, full_size[0], full_size[1])
    inside = inside or style
    values = np.asarray(values, dtype=np.float64)
    voxel_edge = float(np.linalg.norm(np.asarray(index_to_world)[:3, :3], axis=0).min())
    if step is None:
        step = voxel_edge / sample_rate
    exponent = step / voxel_edge
    ndc_to_world = np.linalg.inv(np.asarray(proj) @ np.asarray(view))
    world_to_index = np.linalg.inv(np.asarray(index_to_world))
    origin, direction, seg_len, px, py = pixel_rays(ndc_to_world, full_size, rect)
    o_i = origin @ world_to_index[:3, :3].T + world_to_index[:3, 3]
    d_i = direction @ world_to_index[:3, :3].T
    n = np.array(values.shape, dtype=np.float64)
    t_enter, t_exit = box_interval(o_i, d_i, -0.5, n - 0.5)
    t_enter = np.maximum(t_enter, 0.0)
    t_exit = np.minimum(t_exit, seg_len)
    if meshes is not None:
        t_exit = np.minimum(t_exit, meshes.opaque_t)
    jit = jitter(px, py, frame) if use_jitter else np.zeros(px.shape)

    shape = px.shape
    layer_t = [l[0] for l in meshes.layers] if meshes is not None else []
    layer_rgba = [l[1] for l in meshes.layers] if meshes is not None else []
    next_layer = np.zeros(shape, int)
    in_screen = np.zeros(shape, bool)
    if screen is not None and len(screen.strokes):
        in_screen = screen_values(screen, origin, direction) > 0
    field_at = None
    if envelope is not None:
        field_at = _field_lookup(envelope, n)
    surface_alpha = envelope.opacity if envelope is not None else 0.0

    C = np.zeros(shape + (3,))
    A = np.zeros(shape)
    fmax = np.zeros(shape)
    mip_c = np.zeros(shape + (3,))
    mip_gamma = np.zeros(shape)
    depth = np.full(shape, FAR_DEPTH)
    alive = t_enter < t_exit
    terminated = np.zeros(shape, bool)
    # the envelope along each ray: start side and surface crossings (envelope_crossings)
    start_in = in_screen.copy()
    crossings = np.full(shape + (1,), np.inf)
    # without its surface, the envelope classifies each sample by its own field lookup
    per_sample = field_at is not None and surface_alpha <= 0.0
    if field_at is not None and not per_sample:
        rays = alive & ~in_screen
        h = field_search_step(index_to_world, values.shape, envelope.field.shape, step)
        g0, ts = envelope_crossings(field_at, envelope.threshold, o_i[rays], d_i[rays], t_enter[rays],
                                    t_exit[rays], h)
        start_in[rays] = g0
        crossings = np.full(shape + (ts.shape[1],), np.inf)
        crossings[rays] = ts
    next_surface = np.zeros(shape, int)
    regions = []
    for s in (style, inside):
        regions.append((s.low, s.high, s.inverse_width(), s.gamma, s.compensated_color(*data_range), s.opacity))
    stop_on_opacity = style.gamma <= -1.0 and inside.gamma <= -1.0
    view_z = np.asarray(view)[2]
    to_world_normal = world_to_index[:3, :3].T

    def blend_layer(take):
        i = next_layer[take]
        lc = np.stack(layer_rgba)[i, take[0], take[1]] if len(take[0]) else np.zeros((0, 4))
        lt = np.stack(layer_t)[i, take[0], take[1]]
        A_t = A[take]
        C[take] = C[take] + (1 - A_t)[:, None] * lc[:, :3]
        A[take] = A_t + (1 - A_t) * lc[:, 3]
        d = -(np.sum((origin[take] + lt[:, None] * direction[take]) * view_z[:3], -1) + view_z[3])
        depth[take] = np.where((depth[take] == FAR_DEPTH) & (lc[:, 3] > 0), d, depth[take])
        next_layer[take] += 1

    def draw_surface(rows):
        ts = crossings[rows + (next_surface[rows],)]
        next_surface[rows] += 1
        if surface_alpha <= 0.0:
            return
        ps = o_i[rows] + ts[:, None] * d_i[rows]
        h = n / np.array(envelope.field.shape, np.float64)
        # forward differences over one field texel from the surface point, where the field is
        # the threshold
        grad = np.stack([(field_at(ps + e * h[a]) - envelope.threshold) / h[a] for a, e in enumerate(np.eye(3))], -1)
        normal = grad @ to_world_normal.T
        normal /= np.maximum(np.linalg.norm(normal, axis=-1, keepdims=True), 1e-30)
        shade = 0.25 + 0.75 * np.abs(np.sum(normal * direction[rows], axis=-1))
        c_s = np.asarray(envelope.color)[None, :] * shade[:, None]
        A_r = A[rows]
        C[rows] = C[rows] + ((1 - A_r) * surface_alpha)[:, None] * c_s
        A[rows] = A_r + (1 - A_r) * surface_alpha
        world = origin[rows] + ts[:, None] * direction[rows]
        d = -(world @ view_z[:3] + view_z[3])
        depth[rows] = np.where(depth[rows] == FAR_DEPTH, d, depth[rows])

    def events(before, mask, layers_before=None):
        """In t order, the surface crossings (not after early termination) in front of before and
        the transparent layers in front of layers_before (default: before), on the rays of mask;
        a crossing first where they tie."""
        layers_before = before if layers_before is None else layers_before
        while True:
            s_t = np.take_along_axis(crossings, np.minimum(next_surface, crossings.shape[-1] - 1)[..., None],
                                     -1)[..., 0]
            s_t = np.where((next_surface < crossings.shape[-1]) & ~terminated, s_t, np.inf)
            if layer_t:
                l_t = np.stack(layer_t + [np.full(shape, np.inf)])
                l_t = np.take_along_axis(l_t, next_layer[None], 0)[0]
            else:
                l_t = np.full(shape, np.inf)
            s_ok, l_ok = s_t < before, l_t < layers_before
            take = mask & (s_ok | l_ok)
            if not take.any():
                return
            surface = take & s_ok & ((s_t <= l_t) | ~l_ok)
            if surface.any():
                draw_surface(np.nonzero(surface))
            layer = take & ~surface
            if layer.any():
                blend_layer(np.nonzero(layer))

    k = 0
    while alive.any():
        t = t_enter + (k + jit) * step
        alive &= t <= t_exit
        if not alive.any():
            break
        events(t, alive)
        idx = np.nonzero(alive)
        ti = t[idx]
        p = o_i[idx] + ti[:, None] * d_i[idx]
        if per_sample:
            is_in = in_screen[idx] | (field_at(p) > envelope.threshold)
        else:
            passed = np.sum(crossings[idx] < ti[:, None], axis=-1)
            is_in = start_in[idx] ^ (passed % 2 == 1)

        v = trilinear(values, p)
        low = np.where(is_in, regions[1][0], regions[0][0])
        high = np.where(is_in, regions[1][1], regions[0][1])
        inv_w = np.where(is_in, regions[1][2], regions[0][2])
        gamma = np.where(is_in, regions[1][3], regions[0][3])
        color = np.where(is_in[:, None], regions[1][4], regions[0][4])
        opacity = np.where(is_in, regions[1][5], regions[0][5])
        visible = (v >= low) & (v <= high) & (inv_w != 0.0)
        f = np.where(visible, (v - low) * inv_w, 0.0)
        a = np.where(visible, 1.0 - np.power(np.maximum(1.0 - opacity * f, 0.0), exponent), 0.0)
        c = f[:, None] * color
        fm = fmax[idx]
        delta = np.where(visible & (f > fm), f - fm, 0.0)
        beta = 1.0 - delta * (1.0 + np.minimum(gamma, 0.0))
        Ai, Ci = A[idx], C[idx]
        C[idx] = np.where(visible[:, None], beta[:, None] * Ci + ((1 - beta * Ai) * a)[:, None] * c, Ci)
        A[idx] = np.where(visible, beta * Ai + (1 - beta * Ai) * a, Ai)
        rises = visible & (f > fm)
        fmax[idx] = np.where(rises, f, fm)
        mip_c[idx] = np.where(rises[:, None], c, mip_c[idx])
        mip_gamma[idx] = np.where(rises, np.maximum(gamma, 0.0), mip_gamma[idx])
        first = visible & (a > 0) & (depth[idx] == FAR_DEPTH)
        world = origin[idx] + ti[:, None] * direction[idx]
        d = -(world @ view_z[:3] + view_z[3])
        depth[idx] = np.where(first, d, depth[idx])
        done = ((fmax[idx] >= 1.0) | stop_on_opacity) & (A[idx] >= OPAQUE_ENOUGH)
        alive[idx[0][done], idx[1][done]] = False
        terminated[idx[0][done], idx[1][done]] = True
        k += 1
    # behind the last sample: the crossings up to t_exit (only those were kept) and the layers
    # in front of t_exit, unless the ray stopped early; then the MIP, then the layers left
    events(np.full(shape, np.inf), ~terminated, t_exit)
    C = mip_gamma[..., None] * mip_c + (1 - mip_gamma[..., None]) * C
    A = mip_gamma * fmax + (1 - mip_gamma) * A
    if meshes is not None:
        events(np.full(shape, np.inf), np.ones(shape, bool))     # layers behind the volume
        opaque = np.isfinite(meshes.opaque_t)
        C = C + (1 - A)[..., None] * meshes.opaque_rgba[..., :3]
        A = A + (1 - A) * meshes.opaque_rgba[..., 3]
        d = -(np.sum((origin + np.where(opaque, meshes.opaque_t, 0)[..., None] * direction) * view_z[:3], -1)
              + view_z[3])
        depth = np.where(opaque & (depth == FAR_DEPTH), d, depth)
    return np.concatenate([C, A[..., None]], axis=-1), depth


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
