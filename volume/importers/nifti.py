"""NIfTI-1/-2 (.nii, .nii.gz, .hdr/.img pairs) with nibabel.

Geometry: nibabel's `img.affine`, i.e. the sform when sform_code > 0, else the
qform when qform_code > 0, else nibabel's fallback from the voxel sizes (with a
warning). NIfTI world space is RAS; index_to_patient = RAS_TO_LPS @ affine.
The header's own values are checked first (nibabel repairs some silently: a zero
pixdim becomes 1, a negative one its absolute value): the voxel data must start
after the header (vox_offset), the file must hold all of it, and the geometry in
use must be finite with voxel sizes from MIN_SPACING_MM to MAX_SPACING_MM.
Values: `img.dataobj` slices, which apply scl_slope/scl_inter, read slab by slab
along k so that only one slab of scaled data exists besides the output; the
memory an import needs is checked before anything is allocated.
4D (and 5D with one axis above 1) data: `options.time_index` picks the volume.
nibabel's warnings and log lines become the scan's own through `streams.guarded`.
"""

import os

import numpy as np

from . import RAS_TO_LPS, Scan, ScanImportError, allocate_values, no_progress, references, streams
from .streams import MAX_SPACING_MM, guarded, library_note, name_of, pick_time, put_slab, repair_non_finite, \
    require_volume

MIN_SPACING_MM = 1 / MAX_SPACING_MM     # a nanometre: as far below a millimetre as the largest is above


# -- the reader --------------------------------------------------------------------
def _load(path):
    import nibabel as nib
    try:
        # keep_file_open: one (gzip) stream serves all slabs instead of reopening per slab
        return nib.load(path, keep_file_open=True)
    except FileNotFoundError:
        raise
    except TypeError:
        return nib.load(path)       # formats whose loader takes no keep_file_open
    except Exception as error:      # nibabel's reason, cleaned of quoted header values
        raise ScanImportError(f"{library_note(path, error)} (not a readable NIfTI header)") from None


def _raw_header(img):
    """The header as stored, before nibabel's repairs (`check=False`)."""
    from nibabel.openers import ImageOpener
    holder = img.file_map.get("header") or img.file_map["image"]       # a .nii holds both
    with ImageOpener(holder.filename) as f:
        return type(img.header).from_fileobj(f, check=False)


def _fmt(values):
    return "[" + ", ".join(f"{float(v):g}" for v in values) + "]"


def _check_data_offset(img, raw, path, warnings):
    """A single-file NIfTI's voxels start after its header (vox_offset); the file holds them
    all, and more than them is said (a wrong datatype or dim reads the wrong bytes)."""
    name = name_of(path)
    offset = float(raw["vox_offset"])
    single = bytes(raw["magic"]).rstrip(b"\0") == type(img.header).single_magic
    minimum = type(img.header).single_vox_offset if single else 0
    if not np.isfinite(offset) or offset < minimum:
        raise ScanImportError(
            f"{name}: vox_offset {offset:g} is wrong: the voxel data of a single-file NIfTI starts after "
            f"its {minimum}-byte header, so header bytes would be read as voxels")
    data_path = img.file_map["image"].filename
    if data_path.lower().endswith(".gz"):
        return          # the decompressed size is known only by inflating; nibabel's read checks it
    need = int(offset) + int(np.prod(img.shape, dtype=np.float64)) * img.get_data_dtype().itemsize
    size = os.path.getsize(data_path)
    described = f"dim {' x '.join(map(str, img.shape))}, {img.get_data_dtype().name}, vox_offset {int(offset)}"
    if need > size:
        raise ScanImportError(f"{name}: the file is truncated: its header ({described}) needs {need} bytes, "
                              f"the file has {size}")
    if need < size:
        warnings.append(f"{name}: {size - need} bytes follow the voxel data its header describes ({described}); "
                        "check its dim and datatype")


def _check_sizes(sizes, field, name):
    sizes = np.abs(np.asarray(sizes, dtype=np.float64))
    if not np.all(np.isfinite(sizes)) or np.any(sizes < MIN_SPACING_MM) or np.any(sizes > MAX_SPACING_MM):
        raise ScanImportError(
            f"{name}: {field} {_fmt(sizes)} are not usable voxel sizes: each must be finite and from "
            f"{MIN_SPACING_MM:g} to {MAX_SPACING_MM:g} mm")


def _check_geometry(raw, affine, path, warnings):
    """Refuse the header geometry nibabel would use when it is not finite or degenerate."""
    name = name_of(path)
    sform, qform = int(raw["sform_code"]), int(raw["qform_code"])
    pixdim = np.asarray(raw["pixdim"][1:4], dtype=np.float64)
    if sform > 0:
        srows = np.stack([raw["srow_x"], raw["srow_y"], raw["srow_z"]]).astype(np.float64)
        if not np.all(np.isfinite(srows)):
            raise ScanImportError(f"{name}: the sform (srow_x/y/z {_fmt(srows.ravel())}) is not finite")
        _check_sizes(np.linalg.norm(srows[:, :3], axis=0), "the sform's voxel sizes", name)
    else:
        _check_sizes(pixdim, "pixdim[1:4]", name)
        if np.any(pixdim < 0):
            warnings.append(f"{name}: pixdim[1:4] {_fmt(pixdim)} holds a negative voxel size; NIfTI sizes are "
                            "positive (qfac, pixdim[0], mirrors the k axis): its absolute value was used")
        if qform > 0:
            quatern = np.array([raw["quatern_b"], raw["quatern_c"], raw["quatern_d"], raw["qoffset_x"],
                                raw["qoffset_y"], raw["qoffset_z"]], dtype=np.float64)
            if not np.all(np.isfinite(quatern)):
                raise ScanImportError(f"{name}: the qform (quatern_b/c/d, qoffset_x/y/z {_fmt(quatern)}) "
                                      "is not finite")
    m = affine[:3, :3]
    if not np.all(np.isfinite(affine)) or abs(np.linalg.det(m)) <= 1e-12 * np.prod(np.linalg.norm(m, axis=0)):
        raise ScanImportError(f"{name}: the voxel geometry (affine {_fmt(affine[:3].ravel())}) is not finite "
                              "or degenerate")


def _description(header):
    try:
        text = np.asarray(header["descrip"]).item()
    except (KeyError, ValueError, TypeError):
        return ""
    if isinstance(text, bytes):
        text = text.decode("latin-1", "replace")
    return str(text).strip("\x00 ").strip()


def _geometry_warnings(header):
    try:
        sform, qform = int(header["sform_code"]), int(header["qform_code"])
    except (KeyError, ValueError, TypeError):
        return ["the file has no orientation (Analyze-style header); the voxel sizes were used "
                "with nibabel's default orientation"]
    if sform == 0 and qform == 0:
        return ["the file has no orientation (sform_code and qform_code are 0); the voxel sizes were "
                "used with nibabel's default orientation"]
    return []


def _close(img):
    opener = getattr(getattr(img, "dataobj", None), "_opener", None)
    if opener is not None:
        opener.close_if_mine()


def _slab(img, index, path):
    """One slab of scaled voxels; nibabel's read errors (a short or corrupt file) as one line."""
    try:
        return np.asanyarray(img.dataobj[index])
    except (OSError, EOFError, ValueError) as error:
        raise ScanImportError(f"{name_of(path)}: the voxel data cannot be read: the file is truncated or "
                              f"corrupt ({type(error).__name__})") from None


@guarded("NIfTI")
def read(path, options, progress=no_progress):
    name = name_of(path)
    img = _load(path)
    warnings = []
    try:
        raw = _raw_header(img)
        shape = tuple(int(n) for n in raw["dim"][1:1 + int(raw["dim"][0])]) if 1 <= raw["dim"][0] <= 7 else ()
        if not shape or min(shape) < 1:
            raise ScanImportError(f"{name}: dim {_fmt(raw['dim'])} is not a valid image size "
                                  "(dim[0] axes of at least 1 voxel each)")
        dtype = np.dtype(img.get_data_dtype())
        if dtype.fields is not None or dtype.kind == "c":
            kind = "colour (RGB)" if dtype.fields is not None else "complex"
            raise ScanImportError(f"{name}: {kind} voxels are not supported; convert to one value per voxel")
        spatial = require_volume((shape + (1, 1, 1))[:3], path)
        rest = shape[3:]
        big = [d for d, n in enumerate(rest) if n > 1]
        if len(big) > 1:
            raise ScanImportError(
                f"{name}: {len(shape)}D data of shape {' x '.join(map(str, shape))} has more than one "
                "non-spatial axis; only a single series of volumes (4D) can be imported")
        count = rest[big[0]] if big else 1
        t = pick_time(options.time_index, count, path)
        picked = tuple(t if big and d == big[0] else 0 for d in range(len(rest)))
        _check_data_offset(img, raw, path, warnings)
        affine = np.asarray(img.affine, dtype=np.float64)
        _check_geometry(raw, affine, path, warnings)
        slope = np.array([raw["scl_slope"], raw["scl_inter"]], dtype=np.float64)
        if np.any(np.isinf(slope)):
            warnings.append(f"{name}: scl_slope/scl_inter {_fmt(slope)} are infinite; the values were read "
                            "unscaled (as nibabel does)")

        references.require_memory(spatial, path)
        values = allocate_values(spatial)
        ni, nj, nk = spatial
        step = max(1, min(nk, streams.SLAB_BYTES // (ni * nj * 8)))     # scaled slabs may be float64
        total = -(-nk // step)
        for done, k0 in enumerate(range(0, nk, step), start=1):
            block = _slab(img, (slice(None), slice(None), slice(k0, k0 + step)) + picked, path)
            put_slab(values, k0, block)
            progress(done, total)
    finally:
        _close(img)

    scan = Scan(values=values, index_to_patient=RAS_TO_LPS @ affine, source=path,
                description=_description(img.header),
                warnings=_geometry_warnings(img.header) + warnings)
    if dtype.kind == "f":       # scaled integers are always finite; stored floats may not be
        repair_non_finite(scan, path)
    return scan
