"""A label mask packed for the GPU: LABEL_BITS voxels a texel along k; and a label map's numbers,
LABEL_NUMBERS a texel (bpy-free).

The march interpolates the mask's bits (gpu_shaders/labels.glsl label_at): voxel (i, j, k)
is bit k % LABEL_BITS of texel (i, j, k // LABEL_BITS), which holds the sum of its set bits as a
float32 (exact below 2^24). GPUTexture takes FLOAT buffers only, so a mask sent one voxel a
float would be staged at 4 bytes a voxel (4 GiB for 1024^3, with an R8 texture of 1 GiB);
packed, both staging and texture are 1/LABEL_BITS of that, made from the boolean mask without a
full-size copy.
"""

import numpy as np

from ..constants import LABEL_BITS, LABEL_NUMBERS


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


def numbers_shape(shape):
    ni, nj, nk = shape
    return ni, nj, -(-nk // LABEL_NUMBERS)


def pack_numbers(numbers):
    """float32 array of numbers_shape(numbers.shape) from a uint8 label map (0 none, 1..255): byte b of
    texel (i, j, t) is numbers[i, j, t LABEL_NUMBERS + b] (0 beyond the last k), little-endian, so the
    texel is the whole number sum(n_b 256^b) < 2^24, exact in float32 (the map drawn in its labels'
    colours, gpu_shaders/modes/labels.glsl label_number). 4/3 bytes a voxel staged and on the GPU,
    where an R8 texture takes 4 staged (GPUTexture reads FLOAT buffers only)."""
    numbers = np.asarray(numbers, np.uint8)
    ni, nj, nk = numbers.shape
    nt = -(-nk // LABEL_NUMBERS)
    texels = np.zeros((ni, nj, nt), np.float32)
    for b in range(LABEL_NUMBERS):      # one plane of bytes at a time: no full-size wider copy
        texels[:, :, :len(range(b, nk, LABEL_NUMBERS))] += numbers[:, :, b::LABEL_NUMBERS] * float(256 ** b)
    return texels


def unpack_numbers(texels, shape):
    """The label map of the given shape from pack_numbers()'s texels, as the shader reads it (tests)."""
    k = np.arange(shape[2])
    texel = texels[:, :, k // LABEL_NUMBERS].astype(np.uint32)
    return ((texel >> (8 * (k % LABEL_NUMBERS)).astype(np.uint32)) & 255).astype(np.uint8)
