"""Gradient shading as the shaders compute it (gpu_shaders/gradient.comp; march_common.glsl
index_gradient, world_normal, gradient_opacity, blinn_phong, shade_sample), on arrays of samples.
Written from the formulas, not from modes/shading.py's packing: the lights come as reference.style.Light."""

import math

import numpy as np

from ..constants import GRADIENT_FULL_OPACITY, MAX_LIGHTS
from ..volume.sampling import trilinear


def voxel_gradients(values):
    """The gradient texture (engine/volume_cache.py gradient_texture, gpu_shaders/gradient.comp): at
    every voxel centre the float32 central differences v[i + 1] - v[i - 1] along each axis, the
    neighbour clamped at the faces, times 2^e and rounded to half floats, where e brings the values'
    span to at most 2^14; returns (texels (ni, nj, nk, 3) float16, e)."""
    v = np.asarray(values, np.float32)
    span = float(v.max()) - float(v.min())
    exponent = 0 if not span > 0 else int(min(max(14 - math.ceil(math.log2(span)), -100), 100))
    texels = np.empty(v.shape + (3,), np.float16)
    for axis, n in enumerate(v.shape):
        ahead = np.take(v, np.minimum(np.arange(n) + 1, n - 1), axis=axis)
        behind = np.take(v, np.maximum(np.arange(n) - 1, 0), axis=axis)
        texels[..., axis] = np.ldexp(ahead - behind, exponent)
    return texels, exponent


_last_gradients = [None, None]      # values, and their voxel_gradients per axis as float64 and exponent


def index_gradient(values, p):
    """The volume's gradient at index positions p (m, 3), index space: central differences one voxel
    apart of the interpolated volume, f(p + e) - f(p - e), read as the march reads them: the voxel
    centres' differences (voxel_gradients) interpolated, which equals them in exact arithmetic, times
    min(p + 1, n - p) in the outer half voxel, where the differences clamp at the face."""
    if _last_gradients[0] is not values:      # a render samples one volume's, step after step
        texels, exponent = voxel_gradients(values)
        _last_gradients[:] = values, ([texels[..., axis].astype(np.float64) for axis in range(3)], exponent)
    axes, exponent = _last_gradients[1]
    n = np.array(np.shape(values), np.float64)
    g = np.stack([trilinear(texels, p) for texels in axes], -1)
    return np.ldexp(g, -exponent) * np.clip(np.minimum(p + 1.0, n - p), 0.0, 1.0)


def world_normal(g, world_to_index):
    """Unit world-space normals of index-space gradients (the transpose of world_to_index), zero where
    they vanish."""
    n = g @ np.asarray(world_to_index)[:3, :3]
    length = np.linalg.norm(n, axis=-1, keepdims=True)
    return np.where(length > 1e-20, n / np.maximum(length, 1e-30), 0.0)


def gradient_normal(values, p, world_to_index):
    return world_normal(index_gradient(values, p), world_to_index)


def gradient_opacity(g, weight, inv_width):
    per_voxel = 0.5 * np.linalg.norm(g, axis=-1) * inv_width
    return (1 - weight) + weight * np.minimum(per_voxel / GRADIENT_FULL_OPACITY, 1.0)


def _smoothstep(t):
    t = np.clip(t, 0.0, 1.0)
    return t * t * (3 - 2 * t)


def blinn_phong(c, n, pos, ray_dir, k, lights):
    """Two-sided Blinn-Phong of colours c (m, 3); k = (ambient, diffuse, specular, shininess); lights:
    the scene's Light list (at most MAX_LIGHTS used) or () for a white headlight of strength 1."""
    ambient, diffuse, specular, shininess = k
    v = -ray_dir
    n = np.where(np.sum(n * v, -1, keepdims=True) < 0, -n, n)
    result = ambient * c
    if not lights:
        nl = np.maximum(np.sum(n * v, -1), 0.0)
        spec = np.where(nl > 0, specular * np.power(nl, shininess), 0.0)
        return result + diffuse * nl[:, None] * c + spec[:, None]
    for light in list(lights)[:MAX_LIGHTS]:
        e = np.asarray(light.color, np.float64) * light.energy
        d = np.asarray(light.direction, np.float64)
        if light.kind == 'SUN':
            l = np.broadcast_to(-d, pos.shape)
            e = np.broadcast_to(e, pos.shape)
        else:
            to_light = np.asarray(light.position, np.float64) - pos
            d2 = np.maximum(np.sum(to_light * to_light, -1, keepdims=True), 1e-12)
            l = to_light / np.sqrt(d2)
            e = e / (4 * math.pi ** 2) / d2
            if light.kind == 'SPOT':
                cos_half = math.cos(light.spot_size / 2)
                width = max(light.spot_blend * (1 - cos_half), 1e-6)
                e = e * _smoothstep((np.sum(-l * d, -1, keepdims=True) - cos_half) / width)
        nl = np.maximum(np.sum(n * l, -1), 0.0)
        h = l + v
        h = h / np.maximum(np.linalg.norm(h, axis=-1, keepdims=True), 1e-30)
        nh = np.maximum(np.sum(n * h, -1), 0.0)
        spec = np.where(nl > 0, specular * np.power(nh, shininess), 0.0)
        result = result + e * (diffuse * nl[:, None] * c + spec[:, None])
    return result


def shade_sample(style, x, c, inv_width):
    """The shading modes' sample colours (m, 3) and opacity factors (m,) at the samples x
    (reference.mida.Samples), for a RegionStyle-like style (shade, gradient_opacity, light_source,
    ambient, diffuse, specular, shininess)."""
    factor = np.ones(len(c))
    if not (style.shade or style.gradient_opacity > 0):
        return c, factor
    g = index_gradient(x.values, x.p)
    factor = gradient_opacity(g, style.gradient_opacity, inv_width)
    if style.shade:
        normal = world_normal(g, x.world_to_index)
        if getattr(x, "cuts", None) is not None:      # next to a cut, its normal (reference/cut_normals.py)
            normal = x.cuts.blend(x.p, x.world_position(), x.direction, normal)
        c = blinn_phong(c, normal, x.world_position(), x.direction,
                        coefficients(style), x.lights if style.light_source == "SCENE" else ())
    return c, factor


def coefficients(style):
    return style.ambient, style.diffuse, style.specular, max(style.shininess, 1.0)
