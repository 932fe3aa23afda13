"""How a volume too large for one 3D texture is split into bricks (bpy-free).

A brick plan cuts each axis of an (ni, nj, nk) grid at multiples of a stride S: brick b along an
axis holds voxels b S .. b S + S, so neighbouring bricks share one voxel plane. A sample at index
position p (clamped to [0, n - 1]) is read from brick min(floor(p / S), count - 1), at p - b S in
that brick; its trilinear footprint, voxels floor(p) .. floor(p) + 1, lies inside the brick, so a
bricked volume samples exactly as one texture does: no seams, and every sample (also the
gradient's neighbours) is still one texture read. Since the brick is chosen per sample, the ray
visits bricks front to back by construction and MIDA's order-dependent compositing is unchanged.

Empty space is skipped inside every brick by the volume's macro cells (volume/macro.py), which
are finer than any brick; a brick is uploaded whole.
"""

import functools
import itertools
from dataclasses import dataclass

# Bytes a texel takes in each texture format the volume can be uploaded as (scene.mida.texture_format).
TEXEL_BYTES = {'R16F': 2, 'R32F': 4}

# Bricks one ray-march pass can sample (its sampler slots; gpu_shaders._mida_raymarch).
MAX_BRICKS = 8

# The largest 3D texture the engine creates by default. Mesa's llvmpipe (Mesa 22.3) creates a
# 1024 x 1024 x 769 R16F texture (1.50 GiB) and refuses 1024 x 1024 x 900 (1.76 GiB); drivers
# commonly cap one allocation too.
TEXTURE_BYTES_LIMIT = 1536 << 20

# The GPU memory a volume may take by default (the Volume Memory Budget preference's default): a
# larger one renders through a downsampled copy (reduction_for).
MEMORY_BUDGET_BYTES = 4096 << 20


@dataclass(frozen=True)
class BrickPlan:
    shape: tuple          # the volume's voxels (ni, nj, nk)
    stride: tuple         # S along each axis
    counts: tuple         # bricks along each axis

    @property
    def count(self):
        return self.counts[0] * self.counts[1] * self.counts[2]

    def bricks(self):
        """(first voxel, voxel counts) of each brick, in the shader's order (k fastest)."""
        for b in itertools.product(*(range(c) for c in self.counts)):
            first = tuple(bi * s for bi, s in zip(b, self.stride))
            size = tuple(min(s + 1, n - f) for s, n, f in zip(self.stride, self.shape, first))
            yield first, size

    def brick_of(self, p):
        """The brick index a sample at index position p reads (the shader's brick_of)."""
        b = [min(int(min(max(x, 0.0), n - 1) // s), c - 1)
             for x, n, s, c in zip(p, self.shape, self.stride, self.counts)]
        return (b[0] * self.counts[1] + b[1]) * self.counts[2] + b[2]


def _axis_split(n, count):
    """(stride, bricks) that cut n voxels into at most `count` overlapping bricks."""
    if n <= 1 or count <= 1:
        return max(n, 1), 1
    stride = -(-(n - 1) // count)
    return stride, -(-(n - 1) // stride)


def plan(shape, bytes_per_texel, max_3d_size, texture_bytes=TEXTURE_BYTES_LIMIT, max_bricks=MAX_BRICKS):
    """The plan with the fewest bricks, each within the 3D texture size and texture_bytes; one brick
    when the volume fits one texture; None when more than max_bricks would be needed. Ties cut the
    first axis (numpy's slowest: a brick is then one contiguous run of the voxels). Remembered:
    every frame asks for its volumes' plans (0.9 ms a search)."""
    return _plan(tuple(int(n) for n in shape), int(bytes_per_texel), int(max_3d_size), int(texture_bytes),
                 int(max_bricks))


@functools.lru_cache(maxsize=64)
def _plan(shape, bytes_per_texel, max_3d_size, texture_bytes, max_bricks):
    best = None
    for counts in itertools.product(range(1, max_bricks + 1), repeat=3):
        if counts[0] * counts[1] * counts[2] > max_bricks:
            continue
        splits = [_axis_split(n, c) for n, c in zip(shape, counts)]
        stride = tuple(s for s, _ in splits)
        real = tuple(c for _, c in splits)
        if real != counts:
            continue        # the same cut is found with its real counts
        largest = [min(s + 1, n) for s, n in zip(stride, shape)]
        if max(largest) > max_3d_size or largest[0] * largest[1] * largest[2] * bytes_per_texel > texture_bytes:
            continue
        key = (counts[0] * counts[1] * counts[2], -counts[0], -counts[1])
        if best is None or key < best[0]:
            best = (key, BrickPlan(tuple(shape), stride, real))
    return None if best is None else best[1]


def reduction_for(shape, budget_bytes, max_3d_size, texture_bytes=TEXTURE_BYTES_LIMIT, cpu_bytes_per_voxel=4):
    """The smallest block-mean factor (1: full resolution) whose grid fits the memory budget (its
    float32 copy) and some brick plan in either texture format; the level of detail a volume is
    loaded at. A volume larger than one texture is bricked, not reduced."""
    factor = 1
    while True:
        dims = [-(-n // factor) for n in shape]
        if (dims[0] * dims[1] * dims[2] * cpu_bytes_per_voxel <= budget_bytes
                and plan(dims, max(TEXEL_BYTES.values()), max_3d_size, texture_bytes) is not None):
            return factor
        factor += 1
