"""A label mask packed for the GPU: LABEL_BITS voxels a texel along k (bpy-free).

The march reads the mask at the nearest voxel (gpu_shaders/labels.glsl label_at): voxel (i, j, k)
is bit k % LABEL_BITS of texel (i, j, k // LABEL_BITS), which holds the sum of its set bits as a
float32 (exact below 2^24). GPUTexture takes FLOAT buffers only, so a mask sent one voxel a
float would be staged at 4 bytes a voxel (4 GiB for 1024^3, with an R8 texture of 1 GiB);
packed, both staging and texture are 1/LABEL_BITS of that, made from the boolean mask without a
full-size copy.
"""

import numpy as np

from ..constants import LABEL_BITS


def packed_shape(shape):
    ni, nj, nk = shape
    return ni, nj, -(-nk // LABEL_BITS)


def pack(mask):
    """float32 array of packed_shape(mask.shape): bit b of texel (i, j, t) is mask[i, j, t LABEL_BITS + b]
    (False beyond the last k). The bits are packed little-endian along k, so each texel's bytes
    read as one unsigned integer; it becomes the float once."""
    bytes_per_texel = LABEL_BITS // 8
    packed = np.packbits(np.asarray(mask, dtype=bool), axis=2, bitorder="little")   # (ni, nj, ceil(nk / 8))
    spare = -packed.shape[2] % bytes_per_texel
    if spare:
        packed = np.pad(packed, ((0, 0), (0, 0), (0, spare)))
    return packed.view(f"<u{bytes_per_texel}").astype(np.float32)


def unpack(packed, shape):
    """The mask of the given shape from pack()'s texels, as the shader reads it (tests)."""
    ni, nj, nk = shape
    k = np.arange(nk)
    texel = packed[:, :, k // LABEL_BITS].astype(np.uint32)
    return ((texel >> (k % LABEL_BITS).astype(np.uint32)) & 1).astype(bool)
