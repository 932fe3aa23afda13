"""TIFF stacks with tifffile: one multi-page file, or a folder of numbered slice files.

What is read:
- a multi-page TIFF (plain, tifffile-shaped or ImageJ hyperstack): the pages
  of its one image series are the slices; an ImageJ time axis next to the slice
  axis is chosen with `options.time_index`; channels and RGB(A) samples are refused;
  a file of several image series is refused (naming different page sizes where
  they differ: which series belong together is not in the file);
- a folder: its TIFF files that share a name pattern with a number (slice_1.tif,
  slice_2.tif, ..., slice_10.tif) sorted by that number, not by name; when the
  folder holds several patterns the largest series is read and the rest named
  in a warning;
- one single-page file of such a numbered series: the whole series in its folder.
  A single 2D image that is no part of a series is refused: it is not a volume.
  The slices of a folder must be regular files in it (references.folder_file: a
  symlink out of the folder, a fifo or a device is refused; ReadOptions.
  allow_external_files lifts the folder rule).

Every page's data must lie inside its file (a truncated file is refused, not
read as zeros), and a file must hold all the pages its description promises.

Axes: page row r, column c of slice k -> values[c, r, k] (i = column, j = row,
k = page/slice order). Patient geometry: identity LPS with the spacing, first
voxel centre at the origin: columns run towards the patient's left (+x), rows
towards posterior (+y), slices towards superior (+z); an axial slice shown the
usual radiological way (patient's left on the right of the image, anterior at
the top) lands as DICOM's identity orientation would put it.

Spacing: ImageJ metadata (unit, and "spacing" between slices) with the
resolution tags (pixels per unit); otherwise the resolution tags with their unit
(inch, centimetre, or millimetre/micrometre); else 1 mm. Without a slice spacing
the pixel width is used for it; every assumption is reported as a warning. A
negative ImageJ spacing mirrors the slice axis (with a warning); voxel sizes
must be finite and positive (streams.check_axes).
"""

import math
import os
import re

import numpy as np

from . import ImportCancelled, Scan, ScanImportError, allocate_values, no_progress, streams
from .references import folder_file, open_regular, require_memory
from .streams import (check_axes, guarded, name_of, pick_time, put_slab, repair_non_finite, require_volume,
                      warn_negative)

SUFFIXES = (".tif", ".tiff")
NUMBERED = re.compile(r"^(.*?)(\d+)(\D*)$")      # the last run of digits in a file stem
UNITS_MM = {"mm": 1.0, "millimeter": 1.0, "millimetre": 1.0, "cm": 10.0, "centimeter": 10.0,
            "centimetre": 10.0, "m": 1000.0, "meter": 1000.0, "metre": 1000.0, "um": 1e-3,
            "\u00b5m": 1e-3, "\u03bcm": 1e-3, "micron": 1e-3, "microns": 1e-3, "micrometer": 1e-3,
            "micrometre": 1e-3, "nm": 1e-6, "nanometer": 1e-6, "inch": 25.4, "inches": 25.4, "in": 25.4}
RESUNIT_MM = {2: 25.4, 3: 10.0, 4: 1.0, 5: 1e-3}    # TIFF ResolutionUnit (inch, cm, mm, um)


def natural_key(text):
    """Sort key that orders embedded numbers by value (slice_2 before slice_10)."""
    return [int(part) if part.isdigit() else part.lower() for part in re.split(r"(\d+)", text)]


def _pattern(filename):
    """(prefix, suffix + extension) and the number of a numbered file name, or None."""
    stem, ext = os.path.splitext(filename)
    match = NUMBERED.match(stem)
    if not match or ext.lower() not in SUFFIXES:
        return None
    return (match.group(1), match.group(3) + ext.lower()), int(match.group(2))


def _series_files(folder, chosen=None, warnings=None, allow_external=False):
    """The numbered series in folder (containing `chosen`, or the largest), sorted by number."""
    names = sorted((n for n in os.listdir(folder)
                    if n.lower().endswith(SUFFIXES) and not n.startswith(".")), key=natural_key)
    if not names:
        raise ScanImportError(f"{name_of(folder)}: the folder holds no TIFF files")
    groups = {}
    for n in names:
        found = _pattern(n)
        key, number = found if found else ((n, None), 0)
        groups.setdefault(key, []).append((number, n))
    if chosen is not None:
        found = _pattern(chosen)
        key = found[0] if found else (chosen, None)
    else:
        key = max(groups, key=lambda g: len(groups[g]))
        others = len(names) - len(groups[key])
        if others and warnings is not None:
            warnings.append(f"{others} other TIFF file{'s' if others > 1 else ''} in the folder "
                            f"{'were' if others > 1 else 'was'} not part of the series "
                            f"{key[0]}N{key[1]} and {'were' if others > 1 else 'was'} ignored")
    members = sorted(groups[key])
    numbers = [n for n, _ in members]
    gaps = [(a, b) for a, b in zip(numbers, numbers[1:]) if b - a != 1]
    if gaps and warnings is not None and len(members) > 1:
        where = ", ".join(f"{a} to {b}" for a, b in gaps[:5])
        warnings.append(f"slice numbers are not consecutive (they jump from {where}); "
                        "missing slices were not filled in")
    return [folder_file(folder, n, allow_external) for _, n in members]


def _unit_factor(unit):
    if not unit:
        return None
    text = str(unit).strip().lower().replace("\\u00b5", "\u00b5")
    return UNITS_MM.get(text)


def _spacing(tif, page, warnings):
    """(sx, sy, sz) in millimetres from ImageJ metadata and resolution tags."""
    imagej = tif.imagej_metadata or {}
    factor = _unit_factor(imagej.get("unit"))
    try:
        xres, yres = (float(r) for r in page.resolution)
        unit = int(page.resolutionunit)
    except (TypeError, ValueError, AttributeError):
        xres = yres = 0.0
        unit = 1
    if unit in RESUNIT_MM and factor is None:
        factor = RESUNIT_MM[unit]
    inplane = None
    if factor is not None and xres > 0 and yres > 0 and math.isfinite(xres) and math.isfinite(yres):
        inplane = (factor / xres, factor / yres)
    z = None
    if factor is not None and imagej.get("spacing"):
        try:
            z = float(imagej["spacing"]) * factor
        except (TypeError, ValueError):
            z = math.nan
        if not math.isfinite(z) or z == 0:
            warnings.append("the ImageJ slice spacing is not a finite, non-zero number; it was ignored")
            z = None
    if inplane is None and z is None:
        warnings.append("the TIFF gives no voxel size; 1 mm spacing was assumed")
        return 1.0, 1.0, 1.0
    if inplane is None:
        warnings.append("the TIFF gives no pixel size; 1 mm was assumed in-plane")
        inplane = (1.0, 1.0)
    if z is None:
        z = inplane[0]
        warnings.append(f"the TIFF gives no slice spacing; the pixel width ({z:g} mm) was assumed")
    return inplane[0], inplane[1], z


def _check_data(page, path, size):
    """The page's data lies inside the file (tifffile would read a cut file's missing
    strips as zeros, or fail with a message quoting the file)."""
    ends = [o + n for o, n in zip(page.dataoffsets, page.databytecounts) if n]
    if ends and max(ends) > size:
        raise ScanImportError(f"{name_of(path)} is truncated: page {page.index} needs data up to byte "
                              f"{max(ends)}, the file has {size} bytes")


def _check_page(page, path):
    samples = int(getattr(page, "samplesperpixel", 1) or 1)
    if samples > 1 or len(page.shape) != 2:
        raise ScanImportError(
            f"{name_of(path)}: colour (RGB) or multi-sample images are not supported "
            f"(pages of shape {' x '.join(map(str, page.shape))}); save the stack as greyscale")


class _Slabs:
    """Collects pages (rows x columns) and writes them to values[:, :, k] a slab at a time."""

    def __init__(self, values, dtype, progress):
        columns, rows, self.count = values.shape
        self.values, self.progress = values, progress
        size = max(1, min(self.count, streams.SLAB_BYTES // max(rows * columns * np.dtype(dtype).itemsize, 1)))
        self.block = np.empty((size, rows, columns), dtype=dtype)
        self.k0 = self.filled = 0

    def add(self, page):
        self.block[self.filled] = page.reshape(self.block.shape[1:])
        self.filled += 1
        if self.filled == len(self.block) or self.k0 + self.filled == self.count:
            put_slab(self.values, self.k0, self.block[:self.filled].transpose(2, 1, 0))
            self.k0 += self.filled
            self.filled = 0
        self.progress(self.k0 + self.filled, self.count)


def _plan(series, path, options):
    """(page indices in slice order, their count along the stack) for the file's image series."""
    axes, shape = series.axes, tuple(series.shape)
    if "S" in axes and shape[axes.index("S")] > 1:
        raise ScanImportError(f"{name_of(path)}: colour (RGB) images are not supported; "
                              "save the stack as greyscale")
    stack = [(a, n) for a, n in zip(axes, shape) if a not in "YXS"]
    big = [(pos, a, n) for pos, (a, n) in enumerate(stack) if n > 1]
    if any(a == "C" for _, a, _ in big):
        count = dict((a, n) for a, n in stack)["C"]
        raise ScanImportError(f"{name_of(path)}: multi-channel images ({count} channels) are not supported; "
                              "save one channel as a greyscale stack")
    if not big:
        return None
    time = None
    if len(big) == 2 and any(a == "T" for _, a, _ in big):
        time = next(b for b in big if b[1] == "T")
        big = [b for b in big if b is not time]
    if len(big) != 1:
        raise ScanImportError(f"{name_of(path)}: a {axes} stack of shape {shape} has more than one "
                              "stack axis; only one (slices, plus time) can be imported")
    t = pick_time(options.time_index, time[2] if time else 1, path)
    sizes = [n for _, n in stack]
    pages = []
    for z in range(big[0][2]):
        index = [0] * len(stack)
        index[big[0][0]] = z
        if time:
            index[time[0]] = t
        pages.append(int(np.ravel_multi_index(index, sizes)))
    return pages


def _read_file(tif, path, options, progress, warnings):
    """The stack of one multi-page file, or None when it holds a single 2D image."""
    if len(tif.series) > 1:
        shapes = ", ".join(" x ".join(map(str, s.shape)) for s in tif.series[:4])
        more = f" and {len(tif.series) - 4} more" if len(tif.series) > 4 else ""
        if len({tuple(s.keyframe.shape) for s in tif.series}) > 1:
            raise ScanImportError(f"{name_of(path)}: pages of different sizes ({shapes}{more}) cannot form a volume")
        raise ScanImportError(
            f"{name_of(path)}: the file holds {len(tif.series)} separate image series ({shapes}{more}); "
            "MIDA imports a file holding one: save the pages as one stack (e.g. ImageJ's Save As > Tiff "
            "of the whole stack)")
    series = tif.series[0]
    pages = _plan(series, path, options)
    if pages is None:
        return None
    keyframe = series.keyframe
    _check_page(keyframe, path)
    rows, columns = keyframe.shape
    spacing = _spacing(tif, keyframe, warnings)
    shape = require_volume((columns, rows, len(pages)), path)
    require_memory(shape, path)
    size = tif.filehandle.size
    stored = list(series.pages)
    planes = math.prod(n for a, n in zip(series.axes, series.shape) if a not in "YXS")
    if len(stored) == planes and all(p is not None for p in stored):
        values = allocate_values(shape)
        slabs = _Slabs(values, keyframe.dtype, progress)
        for p in pages:
            _check_data(stored[p], path, size)
            slabs.add(stored[p].asarray())
    else:       # pages tifffile does not index one by one (e.g. ImageJ files over 4 GB)
        end = (series.dataoffset or 0) + planes * rows * columns * keyframe.dtype.itemsize
        if series.dataoffset is None or end > size:
            raise ScanImportError(f"{name_of(path)} is truncated: its description promises {planes} pages of "
                                  f"{columns} x {rows} pixels, the file holds {len(tif.pages)}")
        values = allocate_values(shape)
        slabs = _Slabs(values, keyframe.dtype, progress)
        data = series.asarray().reshape(-1, rows, columns)
        for p in pages:
            slabs.add(data[p])
    return values, spacing, keyframe.dtype


def _read_slices(files, path, progress, warnings):
    import tifffile
    values = None
    for f in files:
        try:
            with open_regular(f, name_of(path)) as handle, tifffile.TiffFile(handle, name=name_of(f)) as tif:
                if len(tif.pages) != 1:
                    raise ScanImportError(f"{name_of(f)} has {len(tif.pages)} pages; a slice series needs "
                                          "one image per file (open a multi-page file on its own)")
                page = tif.pages[0]
                _check_page(page, f)
                if values is None:
                    rows, columns = page.shape
                    spacing = _spacing(tif, page, warnings)
                    dtype = page.dtype
                    shape = require_volume((columns, rows, len(files)), path)
                    require_memory(shape, path)
                    values = allocate_values(shape)
                    slabs = _Slabs(values, dtype, progress)
                elif page.shape != (rows, columns):
                    raise ScanImportError(
                        f"{name_of(f)} is {page.shape[1]} x {page.shape[0]} pixels but {name_of(files[0])} is "
                        f"{columns} x {rows}: slices of different sizes cannot form a volume")
                _check_data(page, f, tif.filehandle.size)
                slabs.add(page.asarray())
        except (ScanImportError, ImportCancelled):
            raise
        except Exception as error:      # the library's text may quote the file
            raise ScanImportError(f"{name_of(f)}: cannot be read as TIFF (corrupt or unsupported file: "
                                  f"{type(error).__name__})") from None
    return values, spacing, dtype


@guarded("TIFF")
def read(path, options, progress=no_progress):
    import tifffile
    warnings = []
    allow = options.allow_external_files
    if os.path.isdir(path):
        files = _series_files(path, warnings=warnings, allow_external=allow)
        if len(files) == 1:
            return read(files[0], options, progress)
        result = _read_slices(files, path, progress, warnings)
        description = f"{len(files)} TIFF slices"
    else:
        with open_regular(path) as handle, tifffile.TiffFile(handle, name=name_of(path)) as tif:
            result = _read_file(tif, path, options, progress, warnings)
        description = "multi-page TIFF"
        if result is None:
            files = _series_files(os.path.dirname(os.path.abspath(path)), os.path.basename(path), warnings,
                                  allow)
            if len(files) < 2:
                raise ScanImportError(
                    f"{name_of(path)}: a single image is not a volume; choose a multi-page TIFF, a folder "
                    "of numbered slices or one slice of such a series")
            result = _read_slices(files, path, progress, warnings)
            description = f"{len(files)} TIFF slices"
    values, spacing, dtype = result
    warn_negative(spacing, "the ImageJ slice spacing", warnings)
    check_axes(np.diag(spacing), path, "the resolution tags and ImageJ spacing")
    scan = Scan(values=values, index_to_patient=np.diag(tuple(spacing) + (1.0,)), source=path,
                description=description, warnings=warnings)
    if np.dtype(dtype).kind == "f":
        repair_non_finite(scan, path)
    return scan
