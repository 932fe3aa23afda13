"""bpy-free importers: medical image files -> `Scan` (float32 voxels in physical units
plus the voxel-to-patient geometry).

Every reader module exposes `read(path, options, progress) -> Scan` and raises
`ScanImportError` with a message for the user. Conventions all readers follow:

- `Scan.values` is float32, indexed [i, j, k]; `Scan.index_to_patient` maps the
  homogeneous index (i, j, k, 1) of a voxel *centre* to patient coordinates in
  millimetres, in DICOM's LPS convention (+x towards the patient's Left, +y
  Posterior, +z Superior). Readers of RAS formats (NIfTI) convert.
- Values are physical: rescale slope/intercept, NIfTI scl_slope/inter applied
  (Hounsfield units for CT).
- Readers allocate the output once (`allocate_values`, in the file's memory
  order) and fill it slice by slice where the format allows, calling `progress(done, total)` as they go;
  `progress` raises `ImportCancelled` to stop.
"""

from dataclasses import dataclass, field

import numpy as np


class ScanImportError(Exception):
    """A file that cannot be imported; the message is shown to the user as is."""


class ImportCancelled(Exception):
    """The user cancelled a running import."""


@dataclass
class RawLayout:
    """How to read headerless raw voxels (the raw-import dialog)."""
    shape: tuple = (0, 0, 0)        # (ni, nj, nk); i varies fastest in the file
    dtype: str = "uint16"           # numpy dtype name: uint8, int16, uint16, int32, uint32, float32, float64
    byte_order: str = "little"      # "little" or "big"
    spacing: tuple = (1.0, 1.0, 1.0)
    header_bytes: int = 0


@dataclass
class ReadOptions:
    series_uid: str = ""            # DICOM: the series to read; "" picks the one with most slices
    time_index: int = 0             # 4D NIfTI/NRRD: the time point (volume) to read
    raw: RawLayout = field(default_factory=RawLayout)
    allow_external_files: bool = False  # let a header reference files outside its folder (references.py)
    orientation: str = ""           # override of the file's axes (volume/orientation.py parse_override)


@dataclass
class Scan:
    values: np.ndarray              # float32 [i, j, k], physical units
    index_to_patient: np.ndarray    # 4x4 float64, voxel index -> patient LPS millimetres
    modality: str = ""              # DICOM modality code ("CT", "MR", "PT", ...), "" when unknown
    units: str = ""                 # "HU" for CT, "" when the values have no unit
    source: str = ""                # the path the user chose
    description: str = ""           # e.g. series description, shown in the UI
    warnings: list = field(default_factory=list)   # non-fatal problems, reported to the user

    @property
    def shape(self):
        return self.values.shape

    @property
    def spacing(self):
        """Voxel size in millimetres along i, j, k."""
        return tuple(float(s) for s in np.linalg.norm(self.index_to_patient[:3, :3], axis=0))


@dataclass
class SeriesInfo:
    """One DICOM series found in a folder (for the series picker)."""
    uid: str
    description: str
    modality: str
    slice_count: int
    rows: int
    columns: int


def no_progress(done, total):
    """The default progress callback: never cancels."""


def allocate_values(shape, order="F"):
    """The float32 output array of a reader, allocated once.

    Order "F" (i varies fastest) is the order of the voxels in NIfTI, NRRD, MetaImage,
    raw and TIFF files, so filling it slab by slab is a straight copy; the VDB is
    written in whatever memory order the array has (orientation.memory_order)."""
    shape = tuple(int(n) for n in shape)
    if len(shape) != 3 or min(shape) < 1:
        raise ScanImportError(f"expected a 3D volume, got shape {shape}")
    return np.empty(shape, dtype=np.float32, order=order)


def affine_from_axes(directions, spacing, origin):
    """4x4 index -> patient matrix from unit axis directions (3 columns), spacing and origin."""
    m = np.eye(4)
    d = np.asarray(directions, dtype=np.float64).reshape(3, 3)
    m[:3, :3] = d * np.asarray(spacing, dtype=np.float64)[None, :]
    m[:3, 3] = np.asarray(origin, dtype=np.float64)
    return m


RAS_TO_LPS = np.diag([-1.0, -1.0, 1.0, 1.0])
