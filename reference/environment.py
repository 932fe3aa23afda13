"""The World's environment texture as the path tracer sees it: a small latitude-longitude map of
radiance, baked once per content on the CPU (engine/world_texture.py reads the World's nodes) and
looked up at its nearest texel, by the shader (gpu_shaders/modes/cinematic.glsl cinematic_world)
and its twin (reference/modes/cinematic.py) alike. bpy-free.

The mapping is Cycles' equirectangular one (direction_to_equirectangular): u = 0.5 - atan2(y, x) /
2 pi (so +x is the image's middle column), v = 0.5 + asin(z) / pi, rows from the bottom (v = 0 is
straight down) as Blender stores an image's pixels."""

import math

import numpy as np

# the baked map: small enough to bake in a blink and to read per collision, fine enough for the
# soft light of an environment (a sharp sun belongs in a Sun light)
MAP_WIDTH = 128
MAP_HEIGHT = 64


def texel_of(directions, shape):
    """(row, column) of the texel each unit direction (m, 3) looks at, in a map of shape (h, w, ...)."""
    d = np.asarray(directions, np.float64)
    h, w = shape[:2]
    u = 0.5 - np.arctan2(d[:, 1], d[:, 0]) / (2.0 * math.pi)
    u = u - np.floor(u)
    v = 0.5 + np.arcsin(np.clip(d[:, 2], -1.0, 1.0)) / math.pi
    return np.minimum((v * h).astype(int), h - 1), np.minimum((u * w).astype(int), w - 1)


def lookup(radiance, directions):
    """The map's radiance (m, 3) towards each unit direction."""
    row, col = texel_of(directions, radiance.shape)
    return np.asarray(radiance, np.float64)[row, col, :3]


def srgb_to_linear(c):
    c = np.asarray(c, np.float64)
    return np.where(c <= 0.04045, c / 12.92, ((c + 0.055) / 1.055) ** 2.4)


def bake(pixels, strength=1.0, size=(MAP_HEIGHT, MAP_WIDTH)):
    """A (h, w, 3) float32 map of an image's linear pixels (H, W, >= 3; rows from the bottom) times
    strength: each texel the mean of the image's pixels whose centres fall in it (an image finer than
    the map), or the pixel at its centre where none does (a coarser one)."""
    src = np.asarray(pixels, np.float64)[..., :3]
    H, W = src.shape[:2]
    h, w = size
    rows = np.minimum((np.arange(H) + 0.5) * h // H, h - 1).astype(int)
    cols = np.minimum((np.arange(W) + 0.5) * w // W, w - 1).astype(int)
    index = (rows[:, None] * w + cols[None, :]).ravel()
    count = np.bincount(index, minlength=h * w)
    out = np.stack([np.bincount(index, src[..., c].ravel(), minlength=h * w) for c in range(3)], axis=1)
    nearest = src[np.minimum(((np.arange(h) + 0.5) * H / h).astype(int), H - 1)][:, np.minimum(
        ((np.arange(w) + 0.5) * W / w).astype(int), W - 1)].reshape(h * w, 3)
    out = np.where(count[:, None] > 0, out / np.maximum(count, 1)[:, None], nearest)
    return (out.reshape(h, w, 3) * strength).astype(np.float32)
