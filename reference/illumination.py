"""The illumination volume as the compute shaders build it (gpu_shaders/illumination_extinction.comp,
illumination_sweep.comp, illumination_ao.comp; engine/illumination.py), on numpy arrays, written from
the formulas: the medium, each light's transmittance swept slice by slice from the light's side, the
ambient occlusion as volumetric obscurance, and the march's lookup (march_common.glsl illumination_at).
Arrays are [i, j, k] over the illumination grid."""

import math

import numpy as np

from ..constants import ILLUMINATION_SIZE, LUT_SIZE, TF2D_GRADIENT_MAX
from ..modes.shading import opacity_extinction
from . import cutters as cutter_twin
from ..volume.sampling import trilinear


def grid_shape(shape, size=ILLUMINATION_SIZE):
    """At most size texels along the longest axis, the others in proportion."""
    scale = min(1.0, size / max(shape))
    return tuple(max(1, int(math.ceil(n * scale - 1e-9))) for n in shape)


def texel_positions(shape, grid):
    """(m..., 3) index positions of the texel centres: p = (q + 0.5) n / m - 0.5."""
    q = np.stack(np.meshgrid(*(np.arange(m, dtype=np.float64) for m in grid), indexing="ij"), -1)
    return (q + 0.5) * (np.asarray(shape, np.float64) / np.asarray(grid, np.float64)) - 0.5


def texel_to_world(index_to_world, shape, grid):
    ratio = np.asarray(shape, np.float64) / np.asarray(grid, np.float64)
    scale = np.diag([*ratio, 1.0])
    scale[:3, 3] = 0.5 * ratio - 0.5
    return np.asarray(index_to_world, np.float64) @ scale


def _table_at(table, f, gradient):
    """A (rows, LUT_SIZE) table at (f, gradient), bilinear between texel centres."""
    rows = table.shape[0]
    x = np.clip(f, 0.0, 1.0) * (LUT_SIZE - 1)
    i = np.minimum(x.astype(np.int64), LUT_SIZE - 2)
    y = np.clip(gradient / TF2D_GRADIENT_MAX, 0.0, 1.0) * (rows - 1)
    j = np.minimum(y.astype(np.int64), max(rows - 2, 0))
    nxt = j + min(rows - 1, 1)
    wx, wy = x - i, y - j
    a = (1 - wx) * table[j, i] + wx * table[j, i + 1]
    b = (1 - wx) * table[nxt, i] + wx * table[nxt, i + 1]
    return (1 - wy) * a + wy * b


def extinction_volume(values, grid, tables, params, inside_at=None, label_opacity=None, meshes_sigma=None,
                      cutters=(), index_to_world=None):
    """(sigma per world unit, inside) over the grid: each texel centre's sample under its region's
    table (tables (2, rows, LUT_SIZE), params (2, 4) low, 1 / width, above, 1 / voxel edge where the
    label map is the region's medium; modes.extinction_rows); inside_at(p) -> bool array: the inside
    region (None: all outside); label_opacity(p): the opacity of the shown label at the voxel nearest
    each index position (0 none), for a region whose medium is the label map; meshes_sigma: the grid's
    extinction of the scene's meshes, added (engine/illumination.py mesh_medium); cutters
    (reference/cutters.py Cutter, with the volume's index_to_world): a texel they cut away holds no
    medium of the volume, and the INSIDE ones reshape the region."""
    values = np.asarray(values, np.float64)
    p = texel_positions(values.shape, grid).reshape(-1, 3)
    inside = np.zeros(len(p), bool) if inside_at is None else np.asarray(inside_at(p), bool)
    cut_away = np.zeros(len(p), bool)
    if cutters:
        m = np.asarray(index_to_world, np.float64)
        world = p @ m[:3, :3].T + m[:3, 3]
        inside = cutter_twin.combine(inside, cutter_twin.force_at(cutters, world))
        cut_away = cutter_twin.hidden(cutters, world)
    v = trilinear(values, p)
    tables = np.asarray(tables, np.float64)
    sigma = np.zeros(len(p))
    gradient_rows = tables.shape[1] > 1
    for region in (0, 1):
        sel = np.flatnonzero(inside == bool(region))
        low, inv_w, above = (float(x) for x in params[region][:3])
        f = (v[sel] - low) * inv_w
        g = np.zeros(len(sel))
        if gradient_rows:
            d = np.stack([trilinear(values, p[sel] + e) - trilinear(values, p[sel] - e) for e in np.eye(3)], -1)
            g = 0.5 * np.linalg.norm(d, axis=-1) * inv_w
        s = np.where((f >= 0) & (inv_w != 0), _table_at(tables[region], f, g), 0.0)
        sigma[sel] = np.where(f > 1, above, s)
        if params[region][3] > 0.0:        # the label map's medium
            opacity = np.zeros(len(sel)) if label_opacity is None else np.asarray(label_opacity(p[sel]), np.float64)
            sigma[sel] = opacity_extinction(opacity, 1.0 / float(params[region][3]))
    sigma[cut_away] = 0.0
    sigma = sigma.reshape(grid)
    if meshes_sigma is not None:
        sigma = sigma + np.asarray(meshes_sigma, np.float64)
    return sigma, inside.reshape(grid)


def shadow_sweep(sigma, light, t2w):
    """A light's transmittance over the grid (reference.style.Light; t2w: texel_to_world): what reaches
    each texel from the light, the texel's own medium left out. The slices along one axis are visited
    away from the light; a texel reads the previous slice where the ray to the light meets it (bilinear,
    1 outside the grid) times exp(-sigma ds) of that slice's texels; a light's size (sun: angle; point:
    radius) widens the read to five taps, the penumbra's growth over one slice."""
    grid = np.array(sigma.shape)
    linear = np.asarray(t2w, np.float64)[:3, :3]
    T = np.ones(sigma.shape)
    if light.kind == 'SUN':
        towards = np.linalg.solve(linear, -np.asarray(light.direction, np.float64))
        axis = int(np.argmax(np.abs(towards)))
        step = -1 if towards[axis] > 0 else 1
        runs = [(grid[axis] - 1 if step < 0 else 0, step)]
        soft = math.tan(0.5 * max(light.size, 0.0))
        at = None
    else:
        at = np.linalg.solve(np.asarray(t2w, np.float64), [*light.position, 1.0])[:3]
        edge = np.linalg.norm(linear, axis=0)
        outside = np.maximum(np.maximum(-at, at - (grid - 1)), 0.0) * edge
        axis = int(np.argmax(outside)) if outside.max() > 0 else int(np.argmax(np.abs(at - (grid - 1) / 2) * edge))
        runs = []
        if at[axis] < grid[axis] - 1:
            runs.append((max(0, math.ceil(at[axis])), 1))
        if at[axis] > 0:
            runs.append((min(grid[axis] - 1, math.floor(at[axis])), -1))
        soft = max(light.size, 0.0)
    u_axis, v_axis = [a for a in range(3) if a != axis]
    uu, vv = np.meshgrid(np.arange(grid[u_axis]), np.arange(grid[v_axis]), indexing="ij")
    for first, step in runs:
        last = grid[axis] if step > 0 else -1
        for number, s in enumerate(range(first, last, step)):
            q = np.zeros(uu.shape + (3,))
            q[..., axis], q[..., u_axis], q[..., v_axis] = s, uu, vv
            if at is None:
                if number == 0:
                    continue                      # nothing between the first slice and the sun
                to_light = np.broadcast_to(towards / abs(towards[axis]), q.shape)
                reaches = np.ones(uu.shape, bool)
                spread = soft
            else:
                w = at - q
                reaches = w[..., axis] * -step >= 1.0
                to_light = w / np.maximum(np.abs(w[..., axis:axis + 1]), 1e-6)
                spread = soft / np.maximum(np.linalg.norm(w @ linear.T, axis=-1), 1e-12)
            ds = np.linalg.norm(to_light @ linear.T, axis=-1)
            before = s - step
            if 0 <= before < grid[axis]:
                passed, extinct = T[_slice(axis, before)], sigma[_slice(axis, before)]
            else:                                 # outside the grid: nothing absorbs
                passed, extinct = np.ones(uu.shape), np.zeros(uu.shape)
            behind = q + to_light
            value = _bilinear(passed, extinct, behind[..., u_axis], behind[..., v_axis], ds)
            if soft > 0:
                r = spread * np.linalg.norm(to_light, axis=-1)
                value = (value + _bilinear(passed, extinct, behind[..., u_axis] + r, behind[..., v_axis], ds)
                         + _bilinear(passed, extinct, behind[..., u_axis] - r, behind[..., v_axis], ds)
                         + _bilinear(passed, extinct, behind[..., u_axis], behind[..., v_axis] + r, ds)
                         + _bilinear(passed, extinct, behind[..., u_axis], behind[..., v_axis] - r, ds)) * 0.2
            T[_slice(axis, s)] = np.where(reaches, value, 1.0)
    return T


def _slice(axis, s):
    index = [slice(None)] * 3
    index[axis] = s
    return tuple(index)


def _bilinear(transmittance, sigma, u, v, ds):
    """The previous slice's T exp(-sigma ds) at (u, v), bilinear, 1 outside the slice."""
    nu, nv = transmittance.shape
    bu, bv = np.floor(u), np.floor(v)
    wu, wv = u - bu, v - bv
    out = np.zeros(np.shape(u))
    for du in (0, 1):
        for dv in (0, 1):
            iu, iv = bu.astype(np.int64) + du, bv.astype(np.int64) + dv
            valid = (iu >= 0) & (iu < nu) & (iv >= 0) & (iv < nv)
            cu, cv = np.clip(iu, 0, nu - 1), np.clip(iv, 0, nv - 1)
            texel = np.where(valid, transmittance[cu, cv] * np.exp(-sigma[cu, cv] * ds), 1.0)
            out += (wu if du else 1 - wu) * (wv if dv else 1 - wv) * texel
    return out


def occlusion(sigma, inside, radii, t2w):
    """The ambient occlusion over the grid: volumetric obscurance, 1 - the mean occupancy
    1 - exp(-sigma radius) over a box of half-width round(radius / texel edge) texels per axis, with
    each region's radius (radii: outside, inside; 0: no occlusion, 1 there); nothing occupies outside
    the grid."""
    edge = np.linalg.norm(np.asarray(t2w, np.float64)[:3, :3], axis=0)
    ao = np.ones(sigma.shape)
    for region, radius in enumerate(radii):
        if radius <= 0:
            continue
        mean = 1.0 - np.exp(-sigma * radius)
        for axis in range(3):
            w = int(round(radius / edge[axis]))
            padded = np.pad(mean, [(w, w) if a == axis else (0, 0) for a in range(3)])
            total = np.zeros(mean.shape)
            for o in range(2 * w + 1):
                total += padded[_slice(axis, slice(o, o + mean.shape[axis]))]
            mean = total / (2 * w + 1)
        ao = np.where(inside == bool(region), 1.0 - mean, ao)
    return ao


def illumination(values, index_to_world, tables, params, lights=(), radii=(0.0, 0.0), inside_at=None,
                 size=ILLUMINATION_SIZE, label_opacity=None, meshes_sigma=None, cutters=()):
    """(m..., 4): the lights' transmittance (at most three; 1 in the channels of none), the occlusion in
    the last channel."""
    grid = grid_shape(np.shape(values), size)
    sigma, inside = extinction_volume(values, grid, tables, params, inside_at, label_opacity, meshes_sigma,
                                      cutters, index_to_world)
    t2w = texel_to_world(index_to_world, np.shape(values), grid)
    out = np.ones(tuple(grid) + (4,))
    for channel, light in enumerate(list(lights)[:3]):
        out[..., channel] = shadow_sweep(sigma, light, t2w)
    out[..., 3] = occlusion(sigma, inside, radii, t2w)
    return out


def lookup(volume, p, shape):
    """The march's read at index positions p (m, 3) of a volume of shape voxels: linear between the
    texel centres, clamped to the edge ones."""
    grid = np.array(volume.shape[:3], np.float64)
    q = (np.asarray(p, np.float64) + 0.5) * grid / np.asarray(shape, np.float64) - 0.5
    return np.stack([trilinear(volume[..., c], q) for c in range(volume.shape[-1])], -1)
