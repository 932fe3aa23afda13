"""Dense voxels and their 3D textures, cached by (file, grid, modification time).

Two layers: the CPU layer (numpy, for histograms and picking) can be filled
without a GPU; the GPU layer is created inside the engine's GPU context. Both
are dropped when no volume in the scene uses them any more (`retain`).

Animations: an unchanged file keeps its entry, so its texture is uploaded once per
animation, not per frame (`counters` count loads and uploads). A numbered sequence
(name_0001.vdb ...; `sequence_frame`/`sequence_path` pick a frame's file as Blender does)
is a new key each frame; `retain` frees the frames the drawn frame no longer uses, and
outside drawing (histograms, picking) at most SEQUENCE_FRAMES_RESIDENT frames of one
numbered family stay besides those the last drawn frame used.
"""

import os
import re
import threading
from dataclasses import dataclass, field

import numpy as np

from ..constants import REACH_UNIT
from ..volume import bricks, label_bits, macro, stats, vdb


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
    cells: np.ndarray = None                        # macro-cell [min, max] (volume/macro.py)
    cell_size: tuple = (macro.CELL_SIZE,) * 3       # macro-cell edge in voxels along i, j, k
    textures: dict = field(default_factory=dict)   # format -> GPUTexture (and ("gradient", format))
    cells_texture: object = None                   # the march's cells (cells_texture)
    cells_texture_key: tuple = ()                  # the visible intervals its reach is for
    cells_data: np.ndarray = None                  # and what it holds (float32, the cells' shape x 2)
    majorant_texture: object = None                # the path tracer's majorant of each cell (majorant_texture)
    majorant_texture_key: tuple = ()
    visible_boxes: dict = field(default_factory=dict)   # frame.visible_box's, per intervals
    note: str = ""                                  # e.g. rendered through a downsampled copy
    _default_range: tuple = None

    @property
    def default_range(self):
        """The histogram's visible range (stats.default_range), computed on first use: a volume whose
        ranges are already set (any saved file the viewport has shown) never pays for it, which is
        0.3 s of the first frame of a 512^3 volume (bench/ttff.py)."""
        if self._default_range is None:
            if self.grid is None:
                return (0.0, 1.0)
            self._default_range = stats.default_range(self.grid.values)
        return self._default_range


_entries = {}
_lock = threading.Lock()
_last_retained = set()
_final_rendered = set()     # keys a final render has drawn (or was about to) since they were cached
SEQUENCE_FRAMES_RESIDENT = 2
# Loads from disk and GPU uploads since start: what tests and the soak check "once per animation" with
counters = {"loads": 0, "texture_uploads": 0, "cells_uploads": 0, "gradient_builds": 0}

_FRAME_DIGITS = re.compile(r"(\d+)(?!.*\d)")


def sequence_frame(scene_frame, frame_start=1, frame_duration=0, frame_offset=0, mode='CLIP'):
    """The file number a numbered sequence shows at scene_frame, as Blender's volume_sequence_frame
    (Volume.frame_start/frame_duration/frame_offset/sequence_mode); None where CLIP shows nothing."""
    if frame_duration <= 0:
        return None
    frame = int(scene_frame) - frame_start + 1
    if mode == 'CLIP':
        if frame < 1 or frame > frame_duration:
            return None
    elif mode == 'EXTEND':
        frame = min(max(frame, 1), frame_duration)
    elif mode == 'REPEAT':
        frame %= frame_duration
        if frame == 0:
            frame = frame_duration
    elif mode == 'PING_PONG':
        period = frame_duration * 2 - 2
        if period <= 0:
            frame = 1
        else:
            frame %= period
            if frame == 0:
                frame = period
            if frame > frame_duration:
                frame = frame_duration * 2 - frame
    return frame + frame_offset


def sequence_path(path, number):
    """path with the last run of digits in its file name (before the extension) replaced by number,
    zero-padded to the same width (Blender's BLI_path_frame_get/BLI_path_frame); unchanged when the
    name has no digits."""
    folder, name = os.path.split(path)
    stem, ext = os.path.splitext(name)
    match = _FRAME_DIGITS.search(stem)
    if match is None:
        return path
    digits = match.group(1)
    stem = stem[:match.start(1)] + f"{number:0{len(digits)}d}" + stem[match.end(1):]
    return os.path.join(folder, stem + ext)


def _family(path):
    """The numbered family of a file (its name with the last digit run masked), or None."""
    folder, name = os.path.split(os.path.normpath(path))
    stem, ext = os.path.splitext(name)
    match = _FRAME_DIGITS.search(stem)
    return None if match is None else (folder, stem[:match.start(1)] + "#" + stem[match.end(1):], ext)


def _bound_family(new_key):
    """Free the least recently loaded frames of new_key's family beyond SEQUENCE_FRAMES_RESIDENT
    (never one the last drawn frame uses). Called with the lock held."""
    family = _family(new_key[0])
    if family is None:
        return
    same = [k for k in _entries if k != new_key and k not in _last_retained and _family(k[0]) == family]
    for key in same[:max(0, len(same) - (SEQUENCE_FRAMES_RESIDENT - 1))]:
        del _entries[key]
        _final_rendered.discard(key)


def resident_keys(path):
    """Cached keys of path's numbered family (path itself if it has no number)."""
    family = _family(path)
    with _lock:
        return [k for k in _entries if (_family(k[0]) == family if family else k[0] == os.path.normpath(path))]


# The 3D texture size every OpenGL 4.x GPU supports; Blender 5.0's gpu.capabilities does not
# report the real one. Larger volumes are bricked (volume/bricks.py).
GUARANTEED_3D_TEXTURE_SIZE = 2048
BYTES_PER_VOXEL = 4     # float32, the CPU copy (and the R32F texture)

# The limits until a render sets them from the add-on preferences (render_engine.update_volume_limits).
DEFAULT_LIMITS = {"max_3d_size": GUARANTEED_3D_TEXTURE_SIZE, "budget_bytes": bricks.MEMORY_BUDGET_BYTES,
                  "texture_bytes": bricks.TEXTURE_BYTES_LIMIT}
_limits = dict(DEFAULT_LIMITS)


def set_limits(budget_bytes=None, max_3d_size=None, texture_bytes=None):
    """The memory budget and the largest texture (add-on preferences), the GPU's 3D texture size."""
    for name, value in (("budget_bytes", budget_bytes), ("max_3d_size", max_3d_size),
                        ("texture_bytes", texture_bytes)):
        if value is not None:
            _limits[name] = int(value)


def limits():
    """The current limits (max_3d_size, budget_bytes, texture_bytes), a copy."""
    return dict(_limits)


def _reduction_note(grid, budget_bytes, max_3d_size, texture_bytes):
    full = grid.full_shape
    size = full[0] * full[1] * full[2] * BYTES_PER_VOXEL
    if size > budget_bytes:
        reason = f"{size / 2**30:.2f} GiB exceed the volume memory budget of {budget_bytes / 2**30:.2f} GiB"
        advice = "raise the Volume Memory Budget"
    else:
        reason = (f"the voxels need more than {bricks.MAX_BRICKS} bricks of the GPU's 3D texture size "
                  f"({max_3d_size}) and the largest texture ({texture_bytes / 2**20:.0f} MiB)")
        advice = "raise the Largest Volume Texture"
    return (f"Rendered at 1/{grid.reduction} resolution ({' x '.join(map(str, grid.shape))} of "
            f"{' x '.join(map(str, full))} voxels): {reason}. The file keeps full resolution; "
            f"{advice} in Preferences > Add-ons > MIDA Paint.")


def cache_key(path, grid_name):
    try:
        mtime = os.stat(path).st_mtime_ns
    except OSError:
        mtime = None
    return (os.path.normpath(path), grid_name, mtime, _limits["budget_bytes"], _limits["max_3d_size"],
            _limits["texture_bytes"])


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
        _bound_family(key)
        if key[2] is None:
            entry.error = f"volume file not found: {path}"
        else:
            counters["loads"] += 1
            try:
                allocate = _gpu_buffer_allocator if with_gpu_buffer else None
                budget, max_size, texture_bytes = key[3:6]
                entry.grid = vdb.read_dense(
                    bundled_openvdb(), path, grid_name, allocate,
                    lambda shape: bricks.reduction_for(shape, budget, max_size, texture_bytes))
                if entry.grid.reduction > 1:
                    entry.note = _reduction_note(entry.grid, budget, max_size, texture_bytes)
                entry.cell_size = macro.cell_edges(entry.grid.voxel_size)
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
        counters["texture_uploads"] += 1
        tex = entry.textures[fmt] = gpu.types.GPUTexture((nk, nj, ni), format=fmt, data=owner)
    return tex


# The gradient at the voxel centres, for shaded styles (march_common.glsl index_gradient): one
# trilinear fetch a shaded sample instead of six (docs/benchmarks.md bench_gradient).
GRADIENT_FORMAT = 'RGBA16F'
GRADIENT_TEXEL_BYTES = 8


def gradient_exponent(value_min, value_max):
    """The power of two the gradient texture holds the gradient times: a central difference is at
    most the values' span, which it brings to at most 2^14, well inside half floats (65504) and far
    from their smallest normal numbers. reference/shading.py voxel_gradients is the twin."""
    span = float(value_max) - float(value_min)
    if not np.isfinite(span) or span <= 0.0:
        return 0
    return int(np.clip(14 - np.ceil(np.log2(span)), -100, 100))


def gradient_texture(entry, fmt):
    """The entry's gradient texture for its fmt voxel texture (GRADIENT_FORMAT, the voxels' shape:
    gpu_shaders/gradient.comp, computed on the GPU from that texture once per volume and format and
    freed with it); None where it would exceed the largest texture, or the GPU refuses it (the
    march then computes the gradient from six fetches). Needs a GPU context."""
    key = ("gradient", fmt)
    if key in entry.textures:
        return entry.textures[key]
    ni, nj, nk = entry.grid.shape
    if ni * nj * nk * GRADIENT_TEXEL_BYTES > _limits["texture_bytes"]:
        return None
    import gpu
    from .. import gpu_shaders
    source = texture(entry, fmt)
    try:
        tex = gpu.types.GPUTexture((nk, nj, ni), format=GRADIENT_FORMAT)
    except Exception:      # the gpu module raises a bare Exception when it cannot allocate
        entry.textures[key] = None
        return None
    shader = gpu_shaders.get("gradient")
    shader.bind()
    shader.uniform_sampler("volume_tex", source)
    shader.image("gradient_img", tex)
    shader.uniform_int("grid", (ni, nj, nk, gradient_exponent(entry.grid.value_min, entry.grid.value_max)))
    gx, gy, gz = gpu_shaders.GRADIENT_GROUP
    gpu.compute.dispatch(shader, -(-nk // gx), -(-nj // gy), -(-ni // gz))
    counters["gradient_builds"] += 1
    entry.textures[key] = tex
    return tex


def cached_gradient(entry):
    """The gradient texture gradient_texture made for the entry (one format at a time), or None."""
    return next((tex for key, tex in entry.textures.items() if isinstance(key, tuple) and key[0] == "gradient"),
                None)


def array_texture(values, fmt):
    """A 3D texture of a numpy [i, j, k] array (a trailing axis: fmt's channels), k the texture's x axis,
    as the shaders read it (.zyx); needs a GPU context."""
    import gpu
    data = np.ascontiguousarray(values, np.float32)
    ni, nj, nk = data.shape[:3]
    return gpu.types.GPUTexture((nk, nj, ni), format=fmt, data=gpu.types.Buffer('FLOAT', data.size, data.ravel()))


def cells_texture(entry, visible_intervals=(), label_cells=None):
    """The entry's macro cells as an RG32F 3D texture for the march, for the value intervals
    (low, high) that the pass's styles can see: a cell some style may see holds its [min, max];
    a cell none sees holds (+inf, -(reach + 1) * REACH_UNIT) with its empty reach
    (macro.empty_reach), which every style's test finds empty and march_common.glsl's
    cell_reach decodes (the reach in the cell's own texel: no second lookup, and an RG texel
    costs the march less than an RGBA one). No intervals: [min, max] everywhere. Uploaded again
    only when the intervals change; needs a GPU context. label_cells: (key, bool cells) that a style
    drawing the labels in their colours sees besides (LabelColours.cells_key, .cells)."""
    key = tuple(visible_intervals) if label_cells is None else (tuple(visible_intervals), label_cells[0])
    if entry.cells_texture is None or entry.cells_texture_key != key:
        data = entry.cells.copy()
        if key:
            seen = macro.visible_cells(entry.cells, visible_intervals, widen=True)
            if label_cells is not None:
                seen |= label_cells[1]
            reach = macro.empty_reach(seen)
            data[~seen, 0] = np.inf
            data[~seen, 1] = -(reach[~seen] + 1.0) * REACH_UNIT
        counters["cells_uploads"] += 1
        entry.cells_texture = None          # the old texture goes before the new one is made
        entry.cells_texture = array_texture(data, 'RG32F')
        entry.cells_texture_key = key
        entry.cells_data = data
    return entry.cells_texture


def majorant_texture(entry, regions, extra=None):
    """The path tracer's majorant of each macro cell (modes/cinematic.py cell_majorants of the cells the
    march reads, cells_texture's: call that first) for the traced regions' packed members, as an R32F 3D
    texture: the tracking reads one texel a cell, where a loop over the style's majorant table cost
    llvmpipe two thirds of a path-traced frame. extra: (key, the meshes' majorant a cell) or None. Made
    again when the cells, the members or the extra change."""
    from ..modes import cinematic
    key = (entry.cells_texture_key, b"".join(np.asarray(m, np.float32).tobytes() for r in regions for m in r),
           extra[0] if extra is not None else ())
    if entry.majorant_texture is None or entry.majorant_texture_key != key:
        entry.majorant_texture = None
        entry.majorant_texture = array_texture(cinematic.cell_majorants(
            entry.cells_data, regions, extra[1] if extra is not None else None), 'R32F')
        entry.majorant_texture_key = key
    return entry.majorant_texture


@dataclass
class LabelRegion:
    """The union of a volume's shown labels on its voxels, for labels as the inside region."""
    key: tuple
    mask: np.ndarray = None                         # bool, the volume's shape
    cells: np.ndarray = None                        # macro-cell [min, max] of the mask (0 or 1)
    error: str = ""
    texture: object = None                          # R32F 3D texture of the mask (label_bits.pack)
    cells_texture: object = None
    opaque_tables: dict = field(default_factory=dict)   # (map, colour table) -> labels_opaque_region's answer
    mask_texture: object = None                     # R16F, a voxel a texel (label_mask_texture); False: refused


_label_regions = {}


def _mtime(path):
    try:
        return os.stat(path).st_mtime_ns
    except OSError:
        return None


def label_region(entry, paths):
    """The cached LabelRegion of the label files `paths` (absolute) on the volume `entry`'s voxels;
    read on first use, keyed by the files' modification times like the scan. Never raises: a label
    that cannot be read (missing, not lined up with the voxels the volume is drawn with) gives the
    region's error and no mask."""
    from ..segmentation import label_io
    key = (entry.key, tuple((os.path.normpath(p), _mtime(p), getattr(p, "value", 0)) for p in paths))
    with _lock:
        region = _label_regions.get(key)
        if region is not None:
            return region
        region = LabelRegion(key)
        try:
            mask = label_io.read_union(bundled_openvdb(), paths, entry.grid.shape, entry.grid.index_to_object)
            region.mask = mask
            region.cells = macro.min_max_cells(mask, entry.cell_size)     # 0/1, from the booleans
        except vdb.VolumeLoadError as exc:
            region.error = str(exc)
        except MemoryError:
            region.error = "not enough memory to read the labels"
        for old in [k for k in _label_regions if k[0] == entry.key]:
            del _label_regions[old]         # one set of labels per volume: a toggled label replaces it
        _label_regions[key] = region
        return region


def label_textures(region):
    """(mask, cells) 3D textures of a LabelRegion: the mask packed LABEL_BITS voxels a texel
    (volume/label_bits.py) as R32F, the cells as RG32F; needs a GPU context."""
    if region.texture is None:
        region.texture = array_texture(label_bits.pack(region.mask), 'R32F')
        region.cells_texture = array_texture(region.cells, 'RG32F')
    return region.texture, region.cells_texture


LABEL_MASK_TEXEL_BYTES = 2        # label_mask_texture's R16F


def label_mask_texture(region):
    """The region's mask unpacked to 0 or 1 a voxel, an R16F 3D texture the march filters in one fetch a
    sample (gpu_shaders/label_unpack.comp from label_textures' packed bits: no full-size staging);
    None where it would exceed the largest texture or the GPU refuses it (the march then interpolates
    the packed bits by hand). Needs a GPU context."""
    if region.mask_texture is None:
        ni, nj, nk = region.mask.shape
        region.mask_texture = False
        if ni * nj * nk * LABEL_MASK_TEXEL_BYTES <= _limits["texture_bytes"]:
            import gpu
            from .. import gpu_shaders
            bits, _ = label_textures(region)
            try:
                tex = gpu.types.GPUTexture((nk, nj, ni), format='R16F')
            except Exception:      # the gpu module raises a bare Exception when it cannot allocate
                return None
            shader = gpu_shaders.get("label_unpack")
            shader.bind()
            shader.uniform_sampler("bits_tex", bits)
            shader.image("mask_img", tex)
            shader.uniform_int("grid", (ni, nj, nk, 0))
            gx, gy, gz = gpu_shaders.GRADIENT_GROUP
            gpu.compute.dispatch(shader, -(-nk // gx), -(-nj // gy), -(-ni // gz))
            region.mask_texture = tex
    return region.mask_texture or None


@dataclass
class LabelMap:
    """A volume's labels as one label map (segmentation/label_map.py), for drawing them in their colours."""
    key: tuple
    numbers: np.ndarray = None                      # uint8, the volume's shape
    error: str = ""
    texture: object = None                          # R32F, LABEL_NUMBERS numbers a texel (label_bits)
    shown_cells: dict = field(default_factory=dict)   # colour table bytes -> its shown cells
    uniform: np.ndarray = None                      # label_map.uniform_cells of the entry's cells
    uniform_texture: object = None


@dataclass
class LabelColours:
    """A label map as one frame draws it: the map, its colour table and the macro cells of its shown labels."""
    map: LabelMap
    table: np.ndarray                               # (LABEL_COUNT + 1, 4) float32
    cells: np.ndarray                               # bool, the entry's cells
    cells_key: tuple

    @property
    def numbers(self):                              # what the numpy twin reads (reference/modes/labels.py)
        return self.map.numbers


_label_maps = {}
_colour_textures = {}


def label_colours(entry, entries):
    """The cached label map of a volume's label list (segmentation.label_map.LabelEntry, in list order)
    on its voxels with the entries' colours, or a string saying why it cannot be drawn. Read on first
    use and again when a file, its number or the list's order changes (not for colours or shown
    flags); the shown cells are kept per colour table. Never raises."""
    from ..segmentation import label_map
    key = (entry.key, tuple((os.path.normpath(e.file), _mtime(e.file), getattr(e.file, "value", 0)) for e in entries))
    with _lock:
        found = _label_maps.get(key)
        if found is None:
            found = LabelMap(key)
            try:
                found.numbers = label_map.read_numbers(bundled_openvdb(), list(entries), entry.grid.shape,
                                                       entry.grid.index_to_object)
            except vdb.VolumeLoadError as exc:
                found.error = str(exc)
            except MemoryError:
                found.error = "not enough memory to read the labels"
            for old in [k for k in _label_maps if k[0] == entry.key]:
                del _label_maps[old]        # one map per volume
            _label_maps[key] = found
        if found.error:
            return found.error
        if found.uniform is None:
            found.uniform = label_map.uniform_cells(found.numbers, entry.cell_size)
        table = label_map.colour_table(list(entries))
        table_key = table.tobytes()
        cells = found.shown_cells.get(table_key)
        if cells is None:
            if len(found.shown_cells) >= 8:
                found.shown_cells.clear()
            cells = found.shown_cells[table_key] = label_map.shown_cells(found.numbers, table, entry.cell_size)
        return LabelColours(found, table, cells, (key, hash(table_key)))


def labels_opaque_region(region, colours):
    """Whether the labels drawn in their colours are exactly the region's: every shown label opaque
    and the region's mask (the shown labels' union) exactly the voxels whose number is a shown label's
    (a hidden label listed later over a shown one's voxels breaks it). Then the first inside sample of a
    ray is a shown label's entry and ends the ray (gpu_shaders/modes/labels.glsl LABELS_OPAQUE). One
    comparison of the volume a colour table, remembered."""
    alphas = colours.table[1:, 3]
    if not np.all((alphas == 0.0) | (alphas == 1.0)):
        return False
    key = (colours.map.key, colours.cells_key[1])       # the map's files and the colour table
    found = region.opaque_tables.get(key)
    if found is None:
        if len(region.opaque_tables) >= 8:
            region.opaque_tables.clear()
        shown = colours.table[:, 3] > 0.0
        found = region.opaque_tables[key] = bool(np.array_equal(shown[colours.numbers], region.mask))
    return found


def label_colour_textures(colours):
    """(numbers, colour table) textures of a LabelColours: the map's R32F 3D texture (made once a map) and
    the table's RGBA32F (LABEL_COUNT + 1) x 1 texture (one a table); needs a GPU context."""
    import gpu
    found = colours.map
    if found.texture is None:
        found.texture = array_texture(label_bits.pack_numbers(found.numbers), 'R32F')
    table_key = colours.cells_key[1]
    table = _colour_textures.get(table_key)
    if table is None:
        if len(_colour_textures) >= 8:
            _colour_textures.clear()
        table = _colour_textures[table_key] = gpu.types.GPUTexture(
            (colours.table.shape[0], 1), format='RGBA32F',
            data=gpu.types.Buffer('FLOAT', colours.table.size, colours.table.ravel()))
    return found.texture, table


def label_uniform_texture(colours):
    """The map's uniform cells (LabelMap.uniform) as an R32F 3D texture, made once a map; GPU context."""
    found = colours.map
    if found.uniform_texture is None:
        found.uniform_texture = array_texture(found.uniform, 'R32F')
    return found.uniform_texture


def retain(keys):
    """Free every entry whose key is not in keys (called inside a GPU context)."""
    with _lock:
        for key in [k for k in _entries if k not in keys]:
            del _entries[key]
        for key in [k for k in _label_regions if k[0] not in keys]:
            del _label_regions[key]
        for key in [k for k in _label_maps if k[0] not in keys]:
            del _label_maps[key]
        _last_retained.clear()
        _last_retained.update(keys)
        _final_rendered.intersection_update(keys)


def first_final_render(keys):
    """True when a final render is about to draw one of these volumes (cache keys) for the first time
    since it was loaded, or before it is: when background renders free Blender's own copy of the
    grids (render_engine.release_blender_volume_trees), once per volume and not on every frame."""
    with _lock:
        new = set(keys) - _final_rendered
        _final_rendered.update(keys)
        return bool(new)


def cached_keys():
    with _lock:
        return set(_entries)


def clear():
    with _lock:
        _entries.clear()
        _label_regions.clear()
        _label_maps.clear()
        _colour_textures.clear()
        _last_retained.clear()
        _final_rendered.clear()
