"""One import, start to end, without Blender: scan file -> checked Scan -> .vdb.

`ImportJob` runs in a worker thread for the UI (progress, cancel) or inline for
scripts and the command line. Nothing is written unless the whole import
succeeds: the VDB is written under a temporary name and renamed.
"""

from dataclasses import dataclass, field
import os
import re
import threading

import numpy as np

from . import stats, vdb
from .importers import ImportCancelled, ReadOptions, ScanImportError, detect

READ_SHARE = 0.85      # progress fraction given to reading; the rest is writing the VDB


@dataclass
class ImportResult:
    vdb_path: str
    grid_name: str
    fmt: str
    modality: str
    units: str
    description: str
    shape: tuple                    # of the scan, [i, j, k] as its reader indexes it (DICOM: columns,
                                    # rows, slices); the VDB holds the same voxels on the axes of
                                    # their memory order (vdb.write_scan), its transform says how
    index_to_patient: np.ndarray    # scan index [i, j, k] -> LPS millimetres
    value_range: tuple              # (min, max) of the voxels
    percentile_range: tuple         # stats.default_range of the voxels
    warnings: list = field(default_factory=list)

    @property
    def spacing(self):
        """Millimetres along i, j, k."""
        return tuple(float(s) for s in np.linalg.norm(self.index_to_patient[:3, :3], axis=0))


def scan_stem(path):
    """A file name for the VDB from the source: file stem, or the folder's name."""
    path = os.path.normpath(path)
    base = os.path.basename(path)
    if os.path.isdir(path) or base.upper() == "DICOMDIR":
        base = os.path.basename(path if os.path.isdir(path) else os.path.dirname(path))
    else:
        for suffix, _fmt in detect.SUFFIXES:
            if base.lower().endswith(suffix):
                base = base[:-len(suffix)]
                break
    return safe_stem(base)


def safe_stem(name):
    """A portable file name: letters, digits, '.', '-' and '_' only."""
    stem = re.sub(r"[^\w.-]+", "_", name.strip()).strip("._")
    return stem or "scan"


def output_path(out_dir, stem, if_exists="RENAME"):
    """The VDB path in out_dir; an existing file is never replaced unless asked.

    if_exists: 'RENAME' adds a number (scan_001.vdb), 'OVERWRITE' replaces, 'ERROR' refuses."""
    path = os.path.join(out_dir, stem + ".vdb")
    if not os.path.exists(path) or if_exists == "OVERWRITE":
        return path
    if if_exists == "ERROR":
        raise ScanImportError(f"{path} exists; choose another name or allow overwriting")
    for n in range(1, 10000):
        candidate = os.path.join(out_dir, f"{stem}_{n:03d}.vdb")
        if not os.path.exists(candidate):
            return candidate
    raise ScanImportError(f"too many files named {stem}_NNN.vdb in {out_dir}")


def grid_name_for(modality):
    """The grid is named after the modality when it is known (ct, mr, ...), else 'density'."""
    return modality.lower() if modality else "density"


class ImportJob:
    """Import `source` into a VDB file, reporting progress (0..1) and honouring cancel()."""

    def __init__(self, openvdb, source, out_path, options=None, fmt=None, on_progress=None):
        self.openvdb = openvdb
        self.source = source
        self.out_path = out_path
        self.options = options or ReadOptions()
        self.fmt = fmt
        self.on_progress = on_progress      # called with the fraction done, in the job's thread
        self.fraction = 0.0
        self.stage = "reading"
        self.result = None
        self.error = ""
        self.cancelled = False
        self._cancel = threading.Event()
        self._thread = None

    # -- progress -----------------------------------------------------------
    def cancel(self):
        self._cancel.set()

    def _progress(self, lo, hi):
        def report(done, total):
            if self._cancel.is_set():
                raise ImportCancelled()
            self.fraction = lo + (hi - lo) * (done / total if total else 1.0)
            if self.on_progress is not None:
                self.on_progress(self.fraction)
        return report

    # -- running --------------------------------------------------------------
    def run(self):
        """Run to the end in this thread; returns the ImportResult or raises ScanImportError/ImportCancelled."""
        fmt = self.fmt or detect.detect_format(self.source)
        self.stage = "reading"
        scan = detect.read_scan(self.source, self.options, self._progress(0.0, READ_SHARE), fmt)
        value_range = (float(scan.values.min()), float(scan.values.max()))
        percentile_range = stats.default_range(scan.values)
        grid_name = grid_name_for(scan.modality)
        self.stage = "writing"
        try:
            vdb.write_scan(self.openvdb, self.out_path, scan, grid_name,
                           progress=self._progress(READ_SHARE, 0.99), background=value_range[0])
        except (ImportCancelled, MemoryError):
            raise
        except Exception as exc:   # openvdb raises plain RuntimeError/IOError
            raise ScanImportError(f"cannot write {self.out_path}: {exc}") from None
        self.fraction = 1.0
        return ImportResult(
            vdb_path=self.out_path, grid_name=grid_name, fmt=fmt, modality=scan.modality,
            units=scan.units, description=scan.description, shape=tuple(scan.shape),
            index_to_patient=np.array(scan.index_to_patient, dtype=np.float64),
            value_range=value_range,
            percentile_range=percentile_range, warnings=list(scan.warnings))

    def start(self):
        """Run in a worker thread; poll `done`, then read `result`, `error` or `cancelled`."""
        self._thread = threading.Thread(target=self.run_and_record, name="MIDA import", daemon=True)
        self._thread.start()

    def run_and_record(self):
        """run(), keeping the outcome in `result`, `error` or `cancelled` instead of raising."""
        try:
            self.result = self.run()
        except ImportCancelled:
            self.cancelled = True
        except ScanImportError as exc:
            self.error = str(exc)
        except MemoryError:
            self.error = f"not enough memory to import {self.source}"
        except Exception as exc:    # a reader bug must not kill Blender; say what happened
            self.error = f"import failed: {type(exc).__name__}: {exc}"

    @property
    def done(self):
        return self._thread is not None and not self._thread.is_alive()
