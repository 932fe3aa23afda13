"""One import, start to end, without Blender: scan file -> checked Scan -> .vdb.

`ImportJob` runs in a worker thread for the UI (progress, cancel) or inline for
scripts and the command line. Nothing is written unless the whole import
succeeds: the VDB is written to an exclusive temporary file, read back and only
then given its name (volume/safe_write.py), which never replaces an existing
file unless the job's if_exists is 'OVERWRITE'.
"""

from dataclasses import dataclass, field
import os
import re
import threading

import numpy as np

from . import safe_write, stats, vdb
from .importers import ImportCancelled, ReadOptions, ScanImportError, detect

READ_SHARE = 0.80      # progress fractions: reading, then writing the VDB up to WRITE_END, then reading it back
WRITE_END = 0.95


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


class OutputPath(str):
    """A .vdb path that carries what to do if the name is taken when the file is finished
    (ImportJob takes it from here, so a caller of output_path need not pass it again)."""

    def __new__(cls, path, if_exists):
        self = super().__new__(cls, path)
        self.if_exists = if_exists
        return self


def output_path(out_dir, stem, if_exists="RENAME"):
    """The VDB path in out_dir; an existing file is never replaced unless asked.

    if_exists: 'RENAME' adds a number (scan_001.vdb), 'OVERWRITE' replaces, 'ERROR' refuses.
    The check here is early feedback only: the name is taken when the file is finished
    (safe_write.publish), so with 'RENAME' two jobs that got the same name here end up
    with two numbered files, and with 'ERROR' the second one fails."""
    path = os.path.join(out_dir, stem + ".vdb")
    if if_exists not in safe_write.IF_EXISTS:
        raise ValueError(f"if_exists must be one of {safe_write.IF_EXISTS}")
    if if_exists == "ERROR" and os.path.exists(path):
        raise ScanImportError(f"{path} exists; choose another name or allow overwriting")
    if if_exists == "RENAME":
        path = next((p for p in safe_write.numbered_names(path) if not os.path.exists(p)), None)
        if path is None:
            raise ScanImportError(f"too many files named {stem}_NNN.vdb in {out_dir}")
    return OutputPath(path, if_exists)


def refuse_output_over_input(out_path, source):
    """ScanImportError when the output would replace the scan being read: the source itself,
    or (for a folder source) a file inside it, which the reader may be reading."""
    if safe_write.same_file(out_path, source) or (
            os.path.isdir(source) and os.path.lexists(out_path) and safe_write.inside(out_path, source)):
        raise ScanImportError(f"the output {out_path} is part of the scan being imported; choose another name")


def grid_name_for(modality):
    """The grid is named after the modality when it is known (ct, mr, ...), else 'density'."""
    return modality.lower() if modality else "density"


class ImportJob:
    """Import `source` into a VDB file, reporting progress (0..1) and honouring cancel()."""

    def __init__(self, openvdb, source, out_path, options=None, fmt=None, on_progress=None, if_exists=None):
        self.openvdb = openvdb
        self.source = source
        self.out_path = out_path            # after run(): the name the file got (numbered with 'RENAME')
        # what to do when out_path is taken at the end: given, or carried by output_path's result;
        # a plain path is never replaced
        self.if_exists = if_exists or getattr(out_path, "if_exists", "ERROR")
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
        """Run to the end in this thread; returns the ImportResult or raises ScanImportError/ImportCancelled.
        Missing folders of out_path are created, and removed again if the import fails."""
        refuse_output_over_input(self.out_path, self.source)
        try:
            created = safe_write.ensure_folder(os.path.dirname(os.path.abspath(self.out_path)))
        except safe_write.WriteError as exc:
            raise ScanImportError(str(exc)) from None
        try:
            return self._run()
        except BaseException:
            safe_write.remove_folders(created)  # a failed or cancelled import leaves no folder behind
            raise

    def _run(self):
        fmt = self.fmt or detect.detect_format(self.source)
        self.stage = "reading"
        scan = detect.read_scan(self.source, self.options, self._progress(0.0, READ_SHARE), fmt)
        value_range = (float(scan.values.min()), float(scan.values.max()))
        percentile_range = stats.default_range(scan.values)
        grid_name = grid_name_for(scan.modality)
        self.stage = "writing"
        try:
            written = vdb.write_scan(self.openvdb, self.out_path, scan, grid_name,
                                     progress=self._progress(READ_SHARE, WRITE_END), background=value_range[0],
                                     if_exists=self.if_exists)
        except safe_write.WriteError as exc:
            raise ScanImportError(str(exc)) from None
        self.out_path = written
        self.fraction = 1.0     # no cancel check here: the file is written
        if self.on_progress is not None:
            self.on_progress(1.0)
        return ImportResult(
            vdb_path=written, grid_name=grid_name, fmt=fmt, modality=scan.modality,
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
