"""Peak host memory of importing a 512x512x300 scan (issue 5: under 3x the float32 size).

    .venv/bin/python bench/memory_import.py [--no-doc]

For each source (the DICOM series bench/bench_import.py generates in out/bench/dicom_512,
and the same voxels as an uncompressed and a gzipped NIfTI), a NEW process imports bpy
and the add-on, resets the peak (VmHWM via /proc/self/clear_refs) and runs the whole
import (read, checks, percentiles, VDB write) through volume.importing.ImportJob. The
figure is the peak resident size over the resident size just before the import,
divided by the float32 size of the volume (512 * 512 * 300 * 4 bytes = 300 MiB).
"""

import argparse
import datetime
import json
import os
import subprocess
import sys
import time

BENCH = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(BENCH)
sys.path.insert(0, BENCH)
from memory_load import proc_status, reset_peak  # noqa: E402
from bench_render import update_doc_section  # noqa: E402

OUT = os.path.join(ROOT, "out", "bench")
DICOM_DIR = os.path.join(OUT, "dicom_512")
TARGET = 3.0
MARK = "memory_import"


def child(source, out_path):
    import bpy  # noqa: F401
    sys.path.insert(0, os.path.join(ROOT, "tools"))
    from mida_cli import load_addon
    load_addon()
    from mida_paint.engine.volume_cache import bundled_openvdb
    from mida_paint.volume import importing
    openvdb = bundled_openvdb()
    if os.path.exists(out_path):
        os.remove(out_path)
    base = proc_status()["VmRSS"]
    assert reset_peak(), "cannot reset VmHWM here"
    start = time.perf_counter()
    result = importing.ImportJob(openvdb, source, out_path).run()
    seconds = time.perf_counter() - start
    peak = proc_status()["VmHWM"]
    n = 1
    for d in result.shape:
        n *= d
    print("RESULT " + json.dumps({"peak_over_base": peak - base, "float32_bytes": 4 * n, "seconds": seconds,
                                  "shape": result.shape}), flush=True)
    os._exit(0)


def nifti_copies():
    """The DICOM voxels as .nii and .nii.gz (written once)."""
    paths = [os.path.join(OUT, "scan_512.nii"), os.path.join(OUT, "scan_512.nii.gz")]
    if all(os.path.exists(p) for p in paths):
        return paths
    import nibabel as nib
    import numpy as np
    sys.path.insert(0, os.path.join(ROOT, "tools"))
    from mida_cli import load_addon
    load_addon()
    from mida_paint.volume.importers import dicom, ReadOptions, no_progress
    scan = dicom.read(DICOM_DIR, ReadOptions(), no_progress)
    stored = np.round(scan.values + 1024.0).astype(np.int16)
    img = nib.Nifti1Image(stored, np.diag([-1.0, -1.0, 1.0, 1.0]) @ scan.index_to_patient)
    img.header.set_slope_inter(1.0, -1024.0)
    for p in paths:
        nib.save(img, p)
    return paths


def main():
    parser = argparse.ArgumentParser()
    parser.add_argument("--no-doc", action="store_true")
    parser.add_argument("--child", nargs=2)
    args = parser.parse_args()
    if args.child:
        child(*args.child)
    if not os.path.isdir(DICOM_DIR):
        sys.exit(f"{DICOM_DIR} is missing: run bench/bench_import.py first (it generates the series)")
    sources = [DICOM_DIR] + nifti_copies()
    rows = []
    for source in sources:
        proc = subprocess.run([sys.executable, __file__, "--child", source, os.path.join(OUT, "memory_import.vdb")],
                              capture_output=True, text=True, timeout=900)
        lines = [l for l in proc.stdout.splitlines() if l.startswith("RESULT ")]
        if not lines:
            sys.exit(proc.stdout + proc.stderr)
        r = json.loads(lines[-1][7:])
        ratio = r["peak_over_base"] / r["float32_bytes"]
        rows.append((os.path.basename(source), ratio, r["seconds"]))
        print(f"{os.path.basename(source):18s} peak over baseline {r['peak_over_base'] / 2**20:7.0f} MiB = "
              f"{ratio:.2f}x float32 ({r['seconds']:.1f} s)")
    os.remove(os.path.join(OUT, "memory_import.vdb"))
    if not args.no_doc:
        lines = [f"Peak host memory of an import, over the process's size before it, as a multiple of the "
                 f"float32 volume (512 x 512 x 300, 300 MiB); target under {TARGET:g}x. "
                 f"bench/memory_import.py, {datetime.date.today()}:", "",
                 "| source | peak / float32 size | import time (s) |", "|---|---|---|"]
        lines += [f"| {name} | {ratio:.2f}x | {seconds:.1f} |" for name, ratio, seconds in rows]
        update_doc_section(os.path.join(ROOT, "docs", "benchmarks.md"), MARK, "\n".join(lines))


if __name__ == "__main__":
    main()
