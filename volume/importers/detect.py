"""Which reader a path needs, and the checks every imported scan passes."""

import os

import numpy as np

from .. import orientation
from . import ScanImportError, ReadOptions, no_progress, references
from .streams import replace_non_finite

DICOM, NIFTI, NRRD, METAIMAGE, TIFF, RAW = "DICOM", "NIFTI", "NRRD", "METAIMAGE", "TIFF", "RAW"

FORMAT_LABELS = {
    DICOM: "DICOM", NIFTI: "NIfTI", NRRD: "NRRD", METAIMAGE: "MetaImage", TIFF: "TIFF stack", RAW: "raw binary",
}

# Longest suffix first, so ".nii.gz" wins over ".gz".
SUFFIXES = (
    (".nii.gz", NIFTI), (".nii", NIFTI),
    (".nrrd", NRRD), (".nhdr", NRRD),
    (".mha", METAIMAGE), (".mhd", METAIMAGE),
    (".tiff", TIFF), (".tif", TIFF),
    (".dcm", DICOM), (".dicom", DICOM), (".ima", DICOM),
    (".raw", RAW), (".bin", RAW), (".dat", RAW),
)

# File-browser filter of the import operator.
FILE_GLOB = "*" + ";*".join(s for s, _ in SUFFIXES) + ";DICOMDIR"

TIFF_SUFFIXES = (".tif", ".tiff")


def suffix_format(path):
    """The format a file name says (its suffix), or None."""
    lower = path.lower()
    for suffix, fmt in SUFFIXES:
        if lower.endswith(suffix):
            return fmt
    return None


def _sniffable(folder, path):
    """Only regular files inside the folder are sniffed: opening a fifo would block, a device
    could be endless, and a symlink out of the folder is no file of the scan (the reader
    refuses it, unopened)."""
    try:
        return references.folder_member(folder, path) is not None
    except ScanImportError:
        return False


def _folder_format(folder):
    """A folder is a TIFF stack when it holds TIFF files and no DICOM; otherwise DICOM."""
    from . import dicom
    has_tiff = False
    for root, _dirs, files in os.walk(folder):
        for name in files:
            if name.lower().endswith(TIFF_SUFFIXES):
                has_tiff = True
            elif _sniffable(folder, os.path.join(root, name)) and dicom.is_dicom_file(os.path.join(root, name)):
                return DICOM
        if has_tiff:
            return TIFF      # numbered slices sit side by side; no need to walk further
    return DICOM            # let the DICOM reader say that the folder holds no images


def detect_format(path):
    """The format of a file or folder, from its name and, for DICOM, its content."""
    if not os.path.exists(path):
        raise ScanImportError(f"no such file or folder: {path}")
    if os.path.isdir(path):
        return _folder_format(path)
    if os.path.basename(path).upper() == "DICOMDIR":
        return DICOM
    fmt = suffix_format(path)
    if fmt is not None:
        return fmt
    from . import dicom
    if dicom.is_dicom_file(path):      # DICOM files often have no extension at all
        return DICOM
    raise ScanImportError(
        f"{os.path.basename(path)}: unknown format. MIDA imports DICOM, NIfTI (.nii, .nii.gz), "
        "NRRD (.nrrd, .nhdr), MetaImage (.mha, .mhd), TIFF stacks and raw binary (.raw)")


READER_MODULES = {DICOM: "dicom", NIFTI: "nifti", NRRD: "nrrd", METAIMAGE: "metaimage", TIFF: "tiff", RAW: "raw"}


def reader(fmt):
    """The reader module of a format (imported on first use: each pulls in its library)."""
    import importlib
    return importlib.import_module(f".{READER_MODULES[fmt]}", __package__)


def read_scan(path, options=None, progress=no_progress, fmt=None):
    """Read any supported file or folder into a checked Scan, with the orientation
    override of `options` applied (whatever the format)."""
    options = options or ReadOptions()
    orientation.parse_override(options.orientation)     # a malformed override reads nothing
    fmt = fmt or detect_format(path)
    references.require_headroom(path)
    scan = reader(fmt).read(path, options, progress)
    check_scan(scan)
    return orientation.apply_override(scan, options.orientation)


def check_scan(scan):
    """The rules every reader's output must meet, whatever the format.

    Fails on what cannot be rendered as a volume; repairs non-finite voxels
    (with a warning) since a few NaNs should not lose the scan.
    """
    values = scan.values
    if values.ndim != 3:
        raise ScanImportError(f"expected a 3D volume, got {values.ndim} dimensions {values.shape}")
    if min(values.shape) < 2:
        raise ScanImportError(
            f"a single image is not a volume (shape {' x '.join(map(str, values.shape))}); "
            "import a series or stack of at least two slices")
    if values.dtype != np.float32:
        raise ScanImportError(f"internal error: reader returned {values.dtype} voxels, not float32")
    m = np.asarray(scan.index_to_patient, dtype=np.float64)
    if m.shape != (4, 4) or not np.all(np.isfinite(m)) or abs(np.linalg.det(m[:3, :3])) < 1e-12:
        raise ScanImportError(f"{os.path.basename(os.path.normpath(scan.source)) or 'the scan'}: its voxel geometry "
                              "(spacing and orientation) is degenerate")
    replace_non_finite(scan)
