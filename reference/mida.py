"""Numpy MIDA ray marcher that samples exactly where the GLSL shader samples.

Conventions shared with gpu_shaders/mida_raymarch.frag:
- pixels are addressed bottom-up (row 0 at the bottom, as in OpenGL and Blender's render passes);
- the ray of pixel (x, y) goes through NDC ((x + 0.5) / W * 2 - 1, ...) from the near to the far plane;
- the volume occupies the voxel-cell box [-0.5, n - 0.5] in index space, voxel centres at integers;
- samples at t = t_enter + (k + jitter) * step, t in world units from the near plane;
- trilinear interpolation with clamp-to-edge.
"""

import numpy as np

from .style import OPAQUE_ENOUGH

FAR_DEPTH = 1.0e10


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


def render_volume(values, index_to_world, style, data_range, view, proj, full_size, rect=None,
                  step=None, sample_rate=1.0, use_jitter=False, frame=0):
    """Premultiplied RGBA (h, w, 4) and view depth (h, w) of one volume, no background.

    step defaults to the smallest world-space voxel edge divided by sample_rate;
    the opacity exponent step / voxel_edge then equals 1 / sample_rate.
    """
    rect = rect or (0, 0, full_size[0], full_size[1])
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
    jit = jitter(px, py, frame) if use_jitter else np.zeros(px.shape)

    shape = px.shape
    C = np.zeros(shape + (3,))
    A = np.zeros(shape)
    fmax = np.zeros(shape)
    mip_c = np.zeros(shape + (3,))
    depth = np.full(shape, FAR_DEPTH)
    alive = t_enter < t_exit
    color = style.compensated_color(*data_range)
    inv_w = style.inverse_width()
    gamma = style.gamma
    view_z = np.asarray(view)[2]
    k = 0
    while alive.any():
        t = t_enter + (k + jit) * step
        alive &= t <= t_exit
        if not alive.any():
            break
        idx = np.nonzero(alive)
        p = o_i[idx] + t[idx][:, None] * d_i[idx]
        v = trilinear(values, p)
        visible = (v >= style.low) & (v <= style.high) & style.visible
        f = np.where(visible, (v - style.low) * inv_w, 0.0)
        a = np.where(visible, 1.0 - np.power(np.maximum(1.0 - style.opacity * f, 0.0), exponent), 0.0)
        c = f[:, None] * color
        fm = fmax[idx]
        delta = np.where(visible & (f > fm), f - fm, 0.0)
        beta = 1.0 - delta * (1.0 + min(gamma, 0.0))
        Ai, Ci = A[idx], C[idx]
        C[idx] = np.where(visible[:, None], beta[:, None] * Ci + ((1 - beta * Ai) * a)[:, None] * c, Ci)
        A[idx] = np.where(visible, beta * Ai + (1 - beta * Ai) * a, Ai)
        rises = visible & (f > fm)
        fmax[idx] = np.where(rises, f, fm)
        mip_c[idx] = np.where(rises[:, None], c, mip_c[idx])
        first = visible & (a > 0) & (depth[idx] == FAR_DEPTH)
        world = origin[idx] + t[idx][:, None] * direction[idx]
        d = -(world @ view_z[:3] + view_z[3])
        depth[idx] = np.where(first, d, depth[idx])
        done = ((fmax[idx] >= 1.0) | (gamma <= -1.0)) & (A[idx] >= OPAQUE_ENOUGH)
        alive[idx[0][done], idx[1][done]] = False
        k += 1
    if gamma > 0:
        C = gamma * mip_c + (1 - gamma) * C
        A = gamma * fmax + (1 - gamma) * A
    return np.concatenate([C, A[..., None]], axis=-1), depth


def over(front_rgba, back_rgba):
    """Premultiplied 'over'."""
    return front_rgba + (1.0 - front_rgba[..., 3:4]) * back_rgba
