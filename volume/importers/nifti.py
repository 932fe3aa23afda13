"""NIfTI-1/-2 (.nii, .nii.gz, .hdr/.img pairs) with nibabel.

Geometry: nibabel's `img.affine`, i.e. the sform when sform_code > 0, else the
qform when qform_code > 0, else nibabel's fallback from the voxel sizes (with a
warning). NIfTI world space is RAS; index_to_patient = RAS_TO_LPS @ affine.
Values: `img.dataobj` slices, which apply scl_slope/scl_inter, read slab by slab
along k so that only one slab of scaled data exists besides the output.
4D (and 5D with one axis above 1) data: `options.time_index` picks the volume.
"""

import numpy as np

from . import RAS_TO_LPS, Scan, ScanImportError, allocate_values, no_progress, streams
from .streams import guarded, name_of, pick_time, put_slab, repair_non_finite, require_volume


def _load(path):
    import nibabel as nib
    try:
        # keep_file_open: one (gzip) stream serves all slabs instead of reopening per slab
        return nib.load(path, keep_file_open=True)
    except FileNotFoundError:
        raise
    except TypeError:
        return nib.load(path)       # formats whose loader takes no keep_file_open
    except Exception as error:
        raise ScanImportError(f"{name_of(path)}: not a readable NIfTI file ({error})") from error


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


@guarded("NIfTI")
def read(path, options, progress=no_progress):
    name = name_of(path)
    img = _load(path)
    try:
        shape = tuple(int(n) for n in img.shape)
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

        affine = np.asarray(img.affine, dtype=np.float64)
        values = allocate_values(spatial)
        ni, nj, nk = spatial
        step = max(1, min(nk, streams.SLAB_BYTES // (ni * nj * 8)))     # scaled slabs may be float64
        total = -(-nk // step)
        for done, k0 in enumerate(range(0, nk, step), start=1):
            block = np.asanyarray(img.dataobj[(slice(None), slice(None), slice(k0, k0 + step)) + picked])
            put_slab(values, k0, block)
            progress(done, total)
    finally:
        _close(img)

    scan = Scan(values=values, index_to_patient=RAS_TO_LPS @ affine, source=path,
                description=_description(img.header), warnings=_geometry_warnings(img.header))
    if dtype.kind == "f":       # scaled integers are always finite; stored floats may not be
        repair_non_finite(scan, path)
    return scan
