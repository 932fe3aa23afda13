"""A volume's 3D textures when it is split into bricks (volume/bricks.py); needs a GPU context.

One brick is the volume's one texture (volume_cache.texture). More are uploaded brick by brick
from the dense CPU copy, so the transient copy is one brick, not the volume.
"""

import numpy as np

from ..volume import bricks
from . import volume_cache


class BrickUploadError(RuntimeError):
    """The GPU refused a brick's texture (out of memory, or a size the driver does not take)."""


def plan_for(entry, texture_format):
    """The brick plan of a cached volume's voxels in texture_format; never None: the cache loads a
    volume at the level of detail some plan of the same limits holds (bricks.reduction_for)."""
    limits = volume_cache.limits()
    return bricks.plan(entry.grid.shape, bricks.TEXEL_BYTES[texture_format], limits["max_3d_size"],
                       limits["texture_bytes"])


def note(entry, plan, texture_format):
    """What the panel and the render report say of a bricked volume ("" for one texture)."""
    if plan.count == 1:
        return ""
    largest = max((size for _, size in plan.bricks()), key=lambda s: s[0] * s[1] * s[2])
    return (f"Full resolution from {plan.count} {texture_format} bricks of up to {' x '.join(map(str, largest))} "
            f"voxels: the volume is larger than one texture (Preferences > Add-ons > MIDA Paint).")


def textures(entry, texture_format, plan):
    """The textures of plan's bricks, in its order, cached on the entry like its one texture."""
    if plan.count == 1:
        try:
            return [volume_cache.texture(entry, texture_format)]
        except Exception as exc:      # the gpu module raises a bare Exception ("See console")
            raise BrickUploadError(f"the GPU could not create a {' x '.join(map(str, entry.grid.shape))} "
                                   f"{texture_format} texture") from exc
    key = ("bricks", texture_format, plan)
    cached = entry.textures.get(key)
    if cached is None:
        entry.textures.clear()      # one upload of the voxels at a time
        cached = entry.textures[key] = [_upload(entry.grid.values, first, size, texture_format)
                                        for first, size in plan.bricks()]
    return cached


def _upload(values, first, size, texture_format):
    import gpu
    block = values[tuple(slice(f, f + n) for f, n in zip(first, size))]
    data = gpu.types.Buffer('FLOAT', block.size, np.ascontiguousarray(block).ravel())
    ni, nj, nk = size
    volume_cache.counters["texture_uploads"] += 1
    try:
        return gpu.types.GPUTexture((nk, nj, ni), format=texture_format, data=data)
    except Exception as exc:      # the gpu module raises a bare Exception with "See console"
        raise BrickUploadError(f"the GPU could not create a {ni} x {nj} x {nk} {texture_format} texture "
                               f"({block.size * bricks.TEXEL_BYTES[texture_format] / 2**20:.0f} MiB)") from exc
