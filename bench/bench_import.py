"""DICOM import benchmark: our reader and VDB writer against pydicom and openvdb alone.

    .venv/bin/python bench/bench_import.py [--rows 512] [--slices 300] [--rounds 3] [--prefault 4]
        [--step-prefault 1.5]
        [--out out/bench/dicom_512] [--no-doc]

1. Generates (once; reused while its parameters match) a CT series of SLICES
   int16 files of ROWS x ROWS, one file per slice, uncompressed Explicit VR
   Little Endian, RescaleIntercept -1024, written with pydicom into
   out/bench/dicom_512 (a body-like ellipse with noise, shuffled file names);
   params.json there records what was generated.
2. Reads every file once (page cache warm), then per round, the peers
   interleaved:
   (a) pydicom alone: `dcmread(path).pixel_array` for every file (pixels
       decoded and dropped), and the same with `pydicom.pixels.pixel_array(path)`
       (pydicom's own fast path that skips building the full dataset);
   (b) `volume.importers.dicom.read`: header pass, sort, geometry, pixels
       rescaled into the slice-major float32 volume (Scan.values: its [i, j, k] view);
   (c) the .vdb: openvdb alone (`FloatGrid(); copyFromArray(buffer);
       openvdb.write`, the C-contiguous array the scan's values are a view of)
       against the project's writer `volume.vdb.write_scan`.
   Also timed: the header pass alone (`dicom.list_series`) and the reader's
   rescaled store into the slice-major volume alone, to show where the read's
   time goes. The peak resident memory over the baseline during (b) is measured once
   (VmHWM reset through /proc/self/clear_refs). Before the rounds some memory
   is touched and freed (--prefault; see the note it prints), and again, untimed,
   before each step that allocates a volume (--step-prefault: the read, the
   openvdb peer, the writer), alike for ours and the peer.
3. Prints medians, the ratios (targets: read <= 1.5x pydicom, write <= 1.5x
   openvdb) and replaces the <!-- bench_import --> section of docs/benchmarks.md.
"""

from __future__ import annotations

import argparse
import datetime
import json
import os
import statistics
import sys
import time

import numpy as np

BENCH = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(BENCH)
sys.path.insert(0, BENCH)
sys.path.insert(0, os.path.join(ROOT, "tools"))

from bench_render import DOC, machine_line, source_state, update_doc_section  # noqa: E402
from memory_load import proc_status, reset_peak  # noqa: E402

MARK = "bench_import"
TARGET = 1.5
MiB = 2**20


# ---------------------------------------------------------------------------
# data

def generate(folder, rows, slices):
    """One int16 file per slice; a marker file records the parameters."""
    from pydicom.dataset import Dataset, FileMetaDataset
    from pydicom.uid import CTImageStorage, ExplicitVRLittleEndian, generate_uid

    stamp = os.path.join(folder, "params.json")
    params = {"rows": rows, "slices": slices, "version": 1}
    if os.path.exists(stamp):
        with open(stamp) as f:
            if json.load(f) == params:
                return False
    os.makedirs(folder, exist_ok=True)
    for name in os.listdir(folder):
        os.remove(os.path.join(folder, name))
    rng = np.random.default_rng(0)
    y, x = np.mgrid[0:rows, 0:rows].astype(np.float32) / rows - 0.5
    series = generate_uid()
    names = rng.permutation(slices)
    spacing, pixel = 0.8, 0.7
    for k in range(slices):
        t = k / max(1, slices - 1)
        body = (x / (0.42 - 0.05 * t)) ** 2 + (y / 0.32) ** 2 < 1.0
        bone = ((x - 0.15) ** 2 + y ** 2 < 0.004) | ((x + 0.15) ** 2 + y ** 2 < 0.004)
        img = np.where(body, 1064.0, 24.0) + np.where(bone, 900.0, 0.0)
        img = (img + rng.normal(0, 20, img.shape)).astype(np.int16)
        meta = FileMetaDataset()
        meta.MediaStorageSOPClassUID = CTImageStorage
        meta.TransferSyntaxUID = ExplicitVRLittleEndian
        ds = Dataset()
        ds.file_meta = meta
        ds.SOPClassUID = CTImageStorage
        ds.SOPInstanceUID = generate_uid()
        meta.MediaStorageSOPInstanceUID = ds.SOPInstanceUID
        ds.PatientID, ds.Modality, ds.SeriesInstanceUID = "BENCH", "CT", series
        ds.SeriesDescription, ds.SeriesNumber, ds.InstanceNumber = "bench CT", 1, k + 1
        ds.ImagePositionPatient = [-rows * pixel / 2, -rows * pixel / 2, -k * spacing]
        ds.ImageOrientationPatient = [1, 0, 0, 0, 1, 0]
        ds.PixelSpacing = [pixel, pixel]
        ds.SliceThickness = spacing
        ds.Rows = ds.Columns = rows
        ds.SamplesPerPixel, ds.PhotometricInterpretation = 1, "MONOCHROME2"
        ds.BitsAllocated, ds.BitsStored, ds.HighBit, ds.PixelRepresentation = 16, 16, 15, 1
        ds.RescaleSlope, ds.RescaleIntercept, ds.RescaleType = 1, -1024, "HU"
        ds.PixelData = img.tobytes()
        ds.save_as(os.path.join(folder, f"IM{names[k]:05d}.dcm"), enforce_file_format=True)
    with open(stamp, "w") as f:
        json.dump(params, f)
    return True


def dicom_files(folder):
    return sorted(os.path.join(folder, n) for n in os.listdir(folder) if n.endswith(".dcm"))


# ---------------------------------------------------------------------------
# peers

def pydicom_dataset(files):
    import pydicom
    for path in files:
        pydicom.dcmread(path).pixel_array


def pydicom_fast(files):
    from pydicom.pixels import pixel_array
    for path in files:
        pixel_array(path)


def store_floor(dicom, values):
    """The reader's store alone: int16 slices [j, i], rescaled to float32, each into its
    contiguous slice of the slice-major volume (what the reader does that the pydicom peer
    does not). Overwrites `values` (the scan's [i, j, k] view of that volume)."""
    buf = values.transpose(2, 1, 0)
    pixels = np.zeros(buf.shape[1:], dtype=np.int16)
    for k in range(buf.shape[0]):
        dicom._store(buf[k], pixels, 1.0, -1024.0)


def in_memory(values):
    """The C-contiguous array the scan's values are a view of: what openvdb alone would be
    handed to write those voxels (a copyFromArray of a transposed view converts it first)."""
    for view in (values, values.transpose(2, 1, 0)):
        if view.flags.c_contiguous:
            return view
    return np.ascontiguousarray(values)


def openvdb_plain(openvdb, path, values):
    grid = openvdb.FloatGrid()
    grid.copyFromArray(values)
    openvdb.write(path, grids=[grid])


def prefault(nbytes):
    """Touch and free nbytes of fresh memory once, so that no step pays this machine's
    first touch of never-used memory (in this VM about 13 us a page, 1 s for 300 MiB,
    against 0.05 s once the memory has been used); returns the seconds it took."""
    t0 = time.perf_counter()
    if nbytes > 0:
        block = np.ones(int(nbytes) // 4, dtype=np.float32)
        del block
    return time.perf_counter() - t0


def timed(fn, *args):
    t0 = time.perf_counter()
    out = fn(*args)
    return time.perf_counter() - t0, out


def cpu_busy_other(seconds_fn):
    """Share of the machine's CPU time used by other processes while seconds_fn runs."""
    def read():
        with open("/proc/stat") as f:
            parts = [int(v) for v in f.readline().split()[1:]]
        busy, total = sum(parts) - parts[3] - parts[4], sum(parts)
        own = os.times()
        return busy, total, own.user + own.system
    b0, t0, o0 = read()
    seconds_fn()
    b1, t1, o1 = read()
    ticks = os.sysconf("SC_CLK_TCK")
    other = (b1 - b0) - (o1 - o0) * ticks
    return max(0.0, other / max(1, t1 - t0))


# ---------------------------------------------------------------------------

def run(args):
    folder = os.path.join(ROOT, args.out)
    t0 = time.perf_counter()
    made = generate(folder, args.rows, args.slices)
    gen_s = time.perf_counter() - t0
    files = dicom_files(folder)
    file_bytes = sum(os.path.getsize(p) for p in files)
    for path in files:                      # warm the page cache for every peer alike
        with open(path, "rb") as f:
            while f.read(1 << 24):
                pass
    volume_bytes = args.rows * args.rows * args.slices * 4
    touch_s = prefault(args.prefault * volume_bytes)
    step_touch = []

    def before_step():
        step_touch.append(prefault(args.step_prefault * volume_bytes))

    import mida_cli
    mida_cli.load_addon()
    import bpy
    bpy.utils.expose_bundled_modules()
    import openvdb
    import pydicom
    from mida_paint.volume import vdb
    from mida_paint.volume.importers import dicom

    def ours_write(path, scan):
        vdb.write_scan(openvdb, path, scan, name="density", if_exists="OVERWRITE")   # same file each round

    vdb_dir = os.path.join(ROOT, "out", "bench")
    plain_path, ours_path = os.path.join(vdb_dir, "import_plain.vdb"), os.path.join(vdb_dir, "import_ours.vdb")
    times = {key: [] for key in ("pydicom", "pydicom_fast", "read", "headers", "store", "openvdb", "write")}
    peak = None
    other = []
    info = {}
    for r in range(args.rounds):
        def round_():
            nonlocal peak
            times["pydicom"].append(timed(pydicom_dataset, files)[0])
            times["pydicom_fast"].append(timed(pydicom_fast, files)[0])
            before_step()
            base = proc_status().get("VmRSS", 0)
            can_peak = r == 0 and reset_peak()
            t, scan = timed(dicom.read, folder)
            times["read"].append(t)
            if can_peak:
                peak = proc_status().get("VmHWM", 0) - base
            times["headers"].append(timed(dicom.list_series, folder)[0])
            before_step()
            times["openvdb"].append(timed(openvdb_plain, openvdb, plain_path, in_memory(scan.values))[0])
            before_step()
            times["write"].append(timed(ours_write, ours_path, scan)[0])
            # last: it overwrites the scan's voxels (no second volume in memory)
            times["store"].append(timed(store_floor, dicom, scan.values)[0])
            info.update(shape=list(scan.shape), spacing=list(scan.spacing), warnings=scan.warnings,
                        dense=scan.values.nbytes)
            # the scan goes with the round: each import starts from the same memory state
        other.append(cpu_busy_other(round_))
        print(f"round {r + 1}: " + ", ".join(f"{k} {v[-1]:.2f} s" for k, v in times.items()), flush=True)
    med = {k: statistics.median(v) for k, v in times.items()}
    dense = info["dense"]
    result = {
        "rows": args.rows, "slices": args.slices, "files": len(files), "file_bytes": file_bytes,
        "generated": made, "generate_s": gen_s, "prefault_s": touch_s, "prefault_x": args.prefault,
        "step_prefault_x": args.step_prefault, "step_prefault_s": step_touch,
        "times": times, "median": med, "writer": "write_scan",
        "shape": info["shape"], "spacing": info["spacing"], "warnings": info["warnings"],
        "peak_bytes": peak, "dense_bytes": dense, "other_cpu": other,
        "vdb_bytes": {"openvdb": os.path.getsize(plain_path), "ours": os.path.getsize(ours_path)},
        "pydicom": pydicom.__version__, "openvdb_module": getattr(openvdb, "__version__", "bundled"),
        "bpy": bpy.app.version_string,
    }
    for path in (plain_path, ours_path):
        os.remove(path)
    return result


def report(res, command):
    m = res["median"]
    read_ratio = m["read"] / m["pydicom"]
    write_ratio = m["write"] / m["openvdb"]
    total_ratio = (m["read"] + m["write"]) / (m["pydicom"] + m["openvdb"])
    ok = lambda r: "yes" if r <= TARGET else "**no**"  # noqa: E731
    rows = [
        ("pydicom: `dcmread(f).pixel_array` per file", m["pydicom"], "1.00", ""),
        ("pydicom: `pydicom.pixels.pixel_array(f)` per file", m["pydicom_fast"],
         f"{m['pydicom_fast'] / m['pydicom']:.2f}", ""),
        ("**ours: `dicom.read`** (headers, sort, pixels -> float32 HU volume)", m["read"],
         f"{read_ratio:.2f}", ok(read_ratio)),
        ("- of which: header pass (`dicom.list_series`: dcmread up to the pixels, grouping)", m["headers"],
         f"{m['headers'] / m['pydicom']:.2f}", ""),
        ("- of which: the rescaled store into the slice-major volume alone (int16 -> float32)",
         m["store"], f"{m['store'] / m['pydicom']:.2f}", ""),
        ("openvdb: `FloatGrid().copyFromArray(buffer)` + `openvdb.write`", m["openvdb"], "1.00", ""),
        (f"**ours: `vdb.{res['writer']}`**", m["write"], f"{write_ratio:.2f}", ok(write_ratio)),
        ("full import: ours read + write vs pydicom + openvdb", m["read"] + m["write"],
         f"{total_ratio:.2f}", ok(total_ratio)),
    ]
    per = lambda k: "/".join(f"{t:.2f}" for t in res["times"][k])  # noqa: E731
    keys = ["pydicom", "pydicom_fast", "read", "headers", "store", "openvdb", "write", None]
    lines = [
        "## DICOM import: reader and VDB writer vs pydicom and openvdb (`bench/bench_import.py`)",
        "",
        f"- Date: {datetime.datetime.now(datetime.timezone.utc):%Y-%m-%d %H:%M} UTC",
        f"- Machine: {machine_line()}",
        f"- Source: {source_state()}",
        f"- pydicom {res['pydicom']}, numpy {np.__version__}, Blender (bpy) {res['bpy']} with its bundled openvdb",
        f"- Command: `{command}`",
        f"- Workload: {res['slices']} files of {res['rows']}x{res['rows']} int16 CT (uncompressed Explicit VR "
        f"Little Endian, {res['file_bytes'] / MiB:.0f} MiB, page cache warm, shuffled file names) -> float32 "
        f"volume {tuple(res['shape'])} ({res['dense_bytes'] / MiB:.0f} MiB), spacing "
        f"{', '.join(f'{s:g}' for s in res['spacing'])} mm. {len(res['times']['read'])} rounds, peers "
        f"interleaved in each round; medians. Other processes used "
        f"{', '.join(f'{100 * o:.0f}%' for o in res['other_cpu'])} of the CPUs during the rounds.",
        "",
        "| step | median s | per-round s | ratio | within 1.5x |",
        "|---|---:|---|---:|---|",
    ]
    for (label, t, ratio, good), key in zip(rows, keys):
        lines.append(f"| {label} | {t:.2f} | {per(key) if key else '-'} | {ratio} | {good} |")
    lines.append("")
    if res["peak_bytes"]:
        lines.append(f"- Peak resident memory during `dicom.read` over the process before it: "
                     f"{res['peak_bytes'] / MiB:.0f} MiB = {res['peak_bytes'] / res['dense_bytes']:.2f}x the "
                     "float32 volume (target < 3x).")
    fast = {k: min(v) for k, v in res["times"].items()}
    lines.append(f"- Fastest rounds (least disturbed by other work): read {fast['read']:.2f} s = "
                 f"{fast['read'] / fast['pydicom']:.2f}x pydicom ({fast['pydicom']:.2f} s), write "
                 f"{fast['write']:.2f} s = {fast['write'] / fast['openvdb']:.2f}x openvdb ({fast['openvdb']:.2f} s), "
                 f"full import {(fast['read'] + fast['write']) / (fast['pydicom'] + fast['openvdb']):.2f}x.")
    if res["prefault_x"]:
        lines.append(f"- Before the rounds the script touches and frees {res['prefault_x']:g}x the volume size of "
                     f"memory ({res['prefault_s']:.2f} s): in this VM the first touch of memory the host has not "
                     "backed yet costs about 13 us a 4 KiB page (1 s for 300 MiB, 0.05 s once backed), which "
                     "would otherwise land on whichever step first grows the process. The VM seems to hand freed "
                     "memory back after a while, so single rounds can still pay it (a read of 1 to 1.5 s "
                     "instead of 0.4 s); the medians keep those out.")
    if res.get("step_prefault_x"):
        st = res["step_prefault_s"]
        lines.append(f"- Before each of the read, the openvdb peer and the writer the script also touches and frees "
                     f"{res['step_prefault_x']:g}x the volume size, untimed (median {statistics.median(st):.2f} s, "
                     f"at most {max(st):.2f} s), so that the step that allocates a volume does not pay the "
                     "host's first touch for whichever step came before it.")
    lines.append(f"- VDB files: openvdb alone {res['vdb_bytes']['openvdb'] / MiB:.0f} MiB, ours "
                 f"{res['vdb_bytes']['ours'] / MiB:.0f} MiB.")
    lines.append("- `write_scan` writes the voxels on `orientation.grid_axes`: their memory order (for the "
                 "slice-major DICOM volume the grid's x axis is the slice axis), with the slice order reversed "
                 "where that order would make the grid left-handed, so every slab it hands to `copyFromArray` "
                 "is a piece of the reader's buffer or that piece with its planes reversed, never a transpose; "
                 "the permutation is in the grid transform (grid index -> patient LPS mm), with the metadata. "
                 "The peer writes the same buffer with an identity transform. Both spend nearly all their "
                 "time in openvdb's own copy and write, so their ratio moves with the machine's load more "
                 "than with either writer (see the per-round figures).")
    rest = m["read"] - m["headers"]
    lines.append(
        f"- Where the read goes: the header pass {m['headers']:.2f} s (needed to group and sort before any "
        f"pixel is placed), then pixels {rest:.2f} s: per file, the pixel data read straight from the offset "
        f"the header pass found (no second parse; uncompressed little-endian slices skip pydicom's decoder, "
        f"compressed ones go through it), then the slice rescaled to float32 straight into its contiguous "
        f"slice of the slice-major volume (the [i, j, k] view of it is `Scan.values`), which alone costs "
        f"{m['store']:.2f} s.")
    lines.append("- Ratios: *read* against `dcmread(f).pixel_array`, the way a pydicom user reads a series; "
                 "`pydicom.pixels.pixel_array(f)` is pydicom's own faster path (it still parses each header; "
                 "the reader's pixel pass does not, it decodes from the offset its header pass found).")
    return "\n".join(lines) + "\n"


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--rows", type=int, default=512)
    ap.add_argument("--slices", type=int, default=300)
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--out", default="out/bench/dicom_512", help="series folder, relative to the repository")
    ap.add_argument("--prefault", type=float, default=4.0,
                    help="touch this many times the float32 volume size of memory first (0: off)")
    ap.add_argument("--step-prefault", type=float, default=1.5,
                    help="touch this many times the volume size, untimed, before each allocating step (0: off)")
    ap.add_argument("--no-doc", action="store_true", help="do not touch docs/benchmarks.md")
    args = ap.parse_args(argv)
    command = "python bench/bench_import.py" + ("" if argv is None and len(sys.argv) == 1
                                                else " " + " ".join(sys.argv[1:] if argv is None else argv))
    res = run(args)
    text = report(res, command)
    print(text)
    with open(os.path.join(ROOT, "out", "bench", "bench_import.json"), "w") as f:
        json.dump(res, f, indent=1, default=float)
    if not args.no_doc:
        update_doc_section(DOC, MARK, text)
    sys.stdout.flush()
    os._exit(0)     # skip bpy's slow interpreter teardown


if __name__ == "__main__":
    main()
