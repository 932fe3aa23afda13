"""Dense voxels and their 3D textures, cached by (file, grid, modification time).

Two layers: the CPU layer (numpy, for histograms and picking) can be filled
without a GPU; the GPU layer is created inside the engine's GPU context. Both
are dropped when no volume in the scene uses them any more (`retain`).
"""

import os
import threading
from dataclasses import dataclass, field

import numpy as np

from ..volume import macro, stats, vdb


def bundled_openvdb():
    import bpy
    bpy.utils.expose_bundled_modules()
    import openvdb
    return openvdb


@dataclass
class CachedVolume:
    key: tuple
    grid: vdb.DenseGrid = None
    error: str = ""
    default_range: tuple = (0.0, 1.0)
    cells: np.ndarray = None                        # macro-cell [min, max] (volume/macro.py)
    cell_size: int = macro.CELL_SIZE
    textures: dict = field(default_factory=dict)   # format -> GPUTexture
    cells_texture: object = None


_entries = {}
_lock = threading.Lock()


def cache_key(path, grid_name):
    try:
        mtime = os.stat(path).st_mtime_ns
    except OSError:
        mtime = None
    return (os.path.normpath(path), grid_name, mtime)


def _gpu_buffer_allocator(count):
    import gpu
    buf = gpu.types.Buffer('FLOAT', count)
    return np.asarray(buf), buf


def get(path, grid_name="", with_gpu_buffer=False):
    """The cached volume for a file and grid; loads it on first use. Never raises."""
    key = cache_key(path, grid_name)
    with _lock:
        entry = _entries.get(key)
        if entry is not None:
            return entry
        entry = CachedVolume(key)
        if key[2] is None:
            entry.error = f"volume file not found: {path}"
        else:
            try:
                allocate = _gpu_buffer_allocator if with_gpu_buffer else None
                entry.grid = vdb.read_dense(bundled_openvdb(), path, grid_name, allocate)
                entry.default_range = stats.default_range(entry.grid.values)
                entry.cells = macro.min_max_cells(entry.grid.values, entry.cell_size)
            except vdb.VolumeLoadError as exc:
                entry.error = str(exc)
            except MemoryError:
                entry.error = f"not enough memory to load {path}"
        _entries[key] = entry
        return entry


def texture(entry, fmt):
    """The entry's 3D texture in format fmt (R16F or R32F); needs a GPU context."""
    tex = entry.textures.get(fmt)
    if tex is None:
        entry.textures.clear()      # one precision at a time: switching frees the other
        import gpu
        values = entry.grid.values
        owner = entry.grid.owner
        if not isinstance(owner, gpu.types.Buffer):
            # Loaded without a GPU (histogram, picking): wrap once and keep the
            # buffer as the CPU copy so the voxels are not held twice.
            owner = gpu.types.Buffer('FLOAT', values.size, values.ravel())
            entry.grid.values = np.asarray(owner).reshape(values.shape)
            entry.grid.owner = owner
            del values
        ni, nj, nk = entry.grid.shape
        tex = entry.textures[fmt] = gpu.types.GPUTexture((nk, nj, ni), format=fmt, data=owner)
    return tex


def cells_texture(entry):
    """The entry's macro-cell min/max grid as an RG32F 3D texture; needs a GPU context."""
    if entry.cells_texture is None:
        import gpu
        ci, cj, ck, _ = entry.cells.shape
        data = gpu.types.Buffer('FLOAT', entry.cells.size, entry.cells.ravel())
        entry.cells_texture = gpu.types.GPUTexture((ck, cj, ci), format='RG32F', data=data)
    return entry.cells_texture


def retain(keys):
    """Free every entry whose key is not in keys (called inside a GPU context)."""
    with _lock:
        for key in [k for k in _entries if k not in keys]:
            del _entries[key]


def cached_keys():
    with _lock:
        return set(_entries)


def clear():
    with _lock:
        _entries.clear()
