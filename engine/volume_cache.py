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
    note: str = ""                                  # e.g. rendered through a downsampled copy


_entries = {}
_lock = threading.Lock()


# The 3D texture size every OpenGL 4.x GPU supports; the real limit is asked for
# inside the engine's GPU context (set_gpu_limits).
GUARANTEED_3D_TEXTURE_SIZE = 2048
BYTES_PER_VOXEL = 4     # float32, the CPU copy (and the R32F texture)

_limits = {"max_3d_size": GUARANTEED_3D_TEXTURE_SIZE, "budget_bytes": 4096 << 20}


def set_limits(budget_bytes=None, max_3d_size=None):
    """The memory budget (add-on preference) and the GPU's 3D texture size limit."""
    if budget_bytes is not None:
        _limits["budget_bytes"] = int(budget_bytes)
    if max_3d_size is not None:
        _limits["max_3d_size"] = int(max_3d_size)


def reduction_for(shape, budget_bytes, max_3d_size):
    """The smallest integer factor that brings a grid within the texture size and the budget."""
    factor = 1
    while True:
        dims = [-(-n // factor) for n in shape]
        if max(dims) <= max_3d_size and dims[0] * dims[1] * dims[2] * BYTES_PER_VOXEL <= budget_bytes:
            return factor
        factor += 1


def _reduction_note(grid, budget_bytes, max_3d_size):
    full = grid.full_shape
    size = full[0] * full[1] * full[2] * BYTES_PER_VOXEL
    reasons = []
    if max(full) > max_3d_size:
        reasons.append(f"{max(full)} voxels exceed the GPU's 3D texture size of {max_3d_size}")
    if size > budget_bytes:
        reasons.append(f"{size / 2**30:.2f} GiB exceed the volume memory budget of {budget_bytes / 2**30:.2f} GiB")
    return (f"Rendered at 1/{grid.reduction} resolution ({' x '.join(map(str, grid.shape))} of "
            f"{' x '.join(map(str, full))} voxels): {'; '.join(reasons)}. The file keeps full resolution; "
            "raise the budget in Preferences > Add-ons > MIDA Paint.")


def cache_key(path, grid_name):
    try:
        mtime = os.stat(path).st_mtime_ns
    except OSError:
        mtime = None
    return (os.path.normpath(path), grid_name, mtime, _limits["budget_bytes"], _limits["max_3d_size"])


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
                budget, max_size = key[3], key[4]
                entry.grid = vdb.read_dense(bundled_openvdb(), path, grid_name, allocate,
                                            lambda shape: reduction_for(shape, budget, max_size))
                if entry.grid.reduction > 1:
                    entry.note = _reduction_note(entry.grid, budget, max_size)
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
