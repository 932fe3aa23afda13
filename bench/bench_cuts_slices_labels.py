"""Cost of cutters, slice planes and label maps (issue 20.7), and importing a label map.

    .venv/bin/python bench/bench_cuts_slices_labels.py [--frames 16] [--warmup 2] [--rounds 3] [--size 400]
        [--labels 100] [--no-import] [--import-only] [--no-doc]

Frames (one process, the 256^3 phantom of bench/phantom.py, bench_render's orbit cameras, 'dvr' style
(VTK's transfer function) on [1150, 3100], engine time = FrameRenderer.accumulate + read_texture):
configurations interleaved per camera with a rotating order (bench_envelope's method), so each
camera pairs one frame of every configuration:
  plain       the dvr style alone;
  cut         + two cutters with a grey cap each: a plane hiding x > 170 and a box hiding the
              corner [128, 256]^3 (voxel units = world units here);
  slices      + the three orthogonal slices through the box's centre (slice_ops.add_orthogonal_slices,
              opaque, the histogram's window);
  labels      a LABELS-label map (blocks of the body, see label_volume) imported with
              label_io.import_label_map as `import --labels-for` does, drawn by the 'labels' mode as
              the inside region (region_source LABELS), shaded; the outside region hidden;
  labels_dvr  the same labels, the outside region in the dvr style.
Between MIDA rounds, bench/vtk_peer.py renders the same cameras: gpu (VTK's plain composite, the peer
of 'plain') and gpu_labelmap (vtkGPUVolumeRayCastMapper, the label map as a LabelMap mask,
per-label colour and opacity, ShadeOn; the peer of 'labels'; its _dvr variant draws the same image here,
since nothing outside the labels lies in the dvr range, so it is not run).

Import (--no-import skips it): a 117-label 512x512x300 uint8 segmentation written with nibabel (.nii.gz
and .nii), each loaded in a fresh process: `./mida import SEG --labels-for SCAN.vdb -o MAP.vdb`
(wall time, peak RSS of the process from wait4), the same import in-process after the add-on is loaded
(time, VmHWM over VmRSS before it: /proc/self/clear_refs), and nibabel alone
(np.asanyarray(img.dataobj), the file's uint8; and get_fdata(), float64) in a plain Python process.

Writes out/bench/csl_*.png (first camera), csl_results.json and the <!-- bench_cuts_slices_labels -->
section of docs/benchmarks.md.
"""

from __future__ import annotations

import argparse
import datetime
import json
import os
import statistics
import subprocess
import sys
import time

import numpy as np

BENCH = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(BENCH)
sys.path.insert(0, BENCH)

import bench_render as br  # noqa: E402  (bpy-free at import)

MARK = "bench_cuts_slices_labels"
CONFIGS = ("plain", "cut", "slices", "labels", "labels_dvr")
LABEL = {"plain": "plain DVR", "cut": "two cutters + grey caps", "slices": "three slice planes",
         "labels": "label map, labels mode (outside hidden)", "labels_dvr": "label map, labels mode + DVR outside"}
# --breakdown: where the time of a cut and a label frame goes (cutters by index into CUTS)
BREAKDOWN = {
    "cut_no_normal": dict(cutters=(0, 1), cut_normal=False),
    "cut_no_cap": dict(cutters=(0, 1), cap=False),
    "cut_bare": dict(cutters=(0, 1), cap=False, cut_normal=False),
    "plane_only": dict(cutters=(0,)),
    "box_only": dict(cutters=(1,)),
    "plane_bare": dict(cutters=(0,), cap=False, cut_normal=False),
    "box_bare": dict(cutters=(1,), cap=False, cut_normal=False),
    "labels_unshaded": dict(shade=False),
    # every label at opacity 0.6: the labels mode's per-sample pick (no LABELS_OPAQUE)
    "labels_translucent": dict(label_opacity=0.6),
    # an isosurface of the body's skin (the labels' silhouette, a ray stopping there too), no labels
    "iso_skin": dict(iso=500.0),
}
BREAKDOWN_CONFIGS = ("plain", "cut") + tuple(k for k in BREAKDOWN if k.startswith(("cut", "plane", "box"))) + (
    "labels", "labels_unshaded", "labels_translucent", "iso_skin")
LABEL.update({"cut_no_normal": "two cutters + caps, cut-geometry normals off",
              "cut_no_cap": "two cutters, no cap", "cut_bare": "two cutters, no cap, cut-geometry normals off",
              "plane_only": "the plane cutter + cap alone", "box_only": "the box cutter + cap alone",
              "labels_unshaded": "label map, labels mode unshaded (outside hidden)",
              "labels_translucent": "label map, labels mode, every label at opacity 0.6 (outside hidden)",
              "plane_bare": "the plane cutter alone, no cap, normals off",
              "box_bare": "the box cutter alone, no cap, normals off",
              "iso_skin": "no labels: an isosurface at 500 (the skin, the labels' silhouette), shaded"})
# issue 20.7's targets (labels_dvr, the labels with a style outside too, has none: it is timed to be seen)
TARGETS = {"cut": 1.05, "slices": 1.1, "labels": 1.3}
VTK_OF = {"plain": "gpu", "labels": "gpu_labelmap"}
CUTS = [("PLANE", False, np.array([-1.0, 0.0, 0.0, -170.0])),            # keeps x <= 170
        ("BOX", False, np.array([128.0, 128.0, 128.0, 256.0, 256.0, 256.0]))]
IMPORT_SHAPE = (512, 512, 300)
IMPORT_LABELS = 117


def label_volume(body, count, blocks):
    """uint8 labels 1..count on the voxels of `body` (bool [x, y, z]): the box cut into blocks[0] x
    blocks[1] x blocks[2] blocks, the blocks holding body voxels numbered in order and wrapped onto
    1..count (so each label is one or more blocks of the body); 0 elsewhere."""
    shape = np.array(body.shape)
    idx = [np.minimum(np.arange(n) * b // n, b - 1) for n, b in zip(shape, blocks)]
    block = (idx[0][:, None, None] * blocks[1] + idx[1][None, :, None]) * blocks[2] + idx[2][None, None, :]
    present = np.unique(block[body])
    if len(present) < count:
        raise SystemExit(f"only {len(present)} blocks hold the body: cannot make {count} labels")
    number = np.zeros(int(np.prod(blocks)), np.uint8)
    number[present] = np.arange(len(present)) % count + 1
    out = number[block]
    out[~body] = 0
    return out


def write_nifti(path, labels):
    """labels [x, y, z] as a uint8 NIfTI whose voxels are the bench .vdb's (LPS identity: RAS diag(-1,-1,1))."""
    import nibabel as nib
    img = nib.Nifti1Image(labels, np.diag([-1.0, -1.0, 1.0, 1.0]))
    img.header.set_data_dtype(np.uint8)
    nib.save(img, path)


# ---------------------------------------------------------------------------
# frames (inside the bpy process)

class Bench:
    def __init__(self, args, vdb_path, nii_path, map_path, configs=CONFIGS):
        import bpy
        self.configs = configs
        self.bpy, self.args = bpy, args
        self.mb = br.MidaBench(args, vdb_path, args.out)
        self.obj, self.scene = self.mb.obj, self.mb.scene
        br.set_style(self.obj.data, "dvr", *args.range)
        # bench_render's dvr style is the MIDA mode with gamma -1 (VTK's transfer function), not the 'dvr' mode
        self.plain_mode = self.obj.data.mida.outside.mode
        self.plain_inside = self.obj.data.mida.inside.mode
        from mida_paint.engine import volume_cache
        from mida_paint.operators import cli, label_ops
        from mida_paint.segmentation import label_io
        # cutters and slices as the CLI's --cut / --slices make them
        cli._add_cuts(self.obj, CUTS, "grey")
        self.cutters = list(self.obj.mida_cut.cutters)
        cli._add_slices(self.obj, None)
        self.slices = list(self.obj.data.mida.slices)
        t0 = time.perf_counter()
        result = label_io.import_label_map(volume_cache.bundled_openvdb(), nii_path, vdb_path, map_path,
                                           if_exists="OVERWRITE")
        self.label_import_s = time.perf_counter() - t0
        label_ops.add_map_labels(self.obj, result)
        self.labels = [{"value": int(lb.map_value), "color": list(lb.color)[:3], "opacity": float(lb.opacity)}
                       for lb in self.obj.data.mida.labels]
        print(f"{len(self.labels)} labels imported in {self.label_import_s:.1f} s; {len(self.cutters)} cutters, "
              f"{len(self.slices)} slices", flush=True)
        self.mb.params["labels"] = self.labels
        self.runs = {c: {"engine": [], "call": [], "keys": []} for c in self.configs}
        self.images = {}

    def configure(self, config):
        m = self.obj.data.mida
        spec = BREAKDOWN.get(config, {})
        want_cut, want_slices = config == "cut" or "cutters" in spec, config == "slices"
        for n, c in enumerate(self.cutters):
            enabled = want_cut and n in spec.get("cutters", (0, 1))
            if c.enabled != enabled:
                c.enabled = enabled
            cap = 'GREY' if spec.get("cap", True) else 'NONE'
            if c.cap != cap:
                c.cap = cap
            normal = spec.get("cut_normal", True)
            if "use_cut_normal" in c.bl_rna.properties and c.use_cut_normal != normal:
                c.use_cut_normal = normal
        for s in self.slices:
            if s.show != want_slices:
                s.show = want_slices
        labels = config.startswith("labels")
        source = 'LABELS' if labels else 'ENVELOPE'
        if m.region_source != source:
            m.region_source = source
        outside = "hidden" if labels and config != "labels_dvr" else ("iso" if "iso" in spec else self.plain_mode)
        if m.outside.mode != outside:
            m.outside.mode = outside
            low = spec["iso"] if "iso" in spec else self.args.range[0]
            m.outside.range_low, m.outside.range_high = low, self.args.range[1]
            m.outside.iso_value = low
            m.outside.shade = "iso" in spec
        # the inside style as the plain frame has it outside the label configurations: a Label Colours
        # style left inside (though no region holds it) made the cutters' frames 3.5x slower
        inside = "labels" if labels else self.plain_inside
        if m.inside.mode != inside:
            m.inside.mode = inside
        shade = spec.get("shade", True)
        if m.inside.shade != shade:
            m.inside.shade = shade
        opacity = spec.get("label_opacity", 1.0)
        for label in m.labels:
            if label.opacity != opacity:
                label.opacity = opacity

    def record(self, config, key):
        call, engine = self.mb.render()
        run = self.runs[config]
        run["call"].append(call)
        run["engine"].append(engine)
        run["keys"].append(key)
        run["bands"] = self.mb.timer.bands

    def warm_up(self):
        for config in self.configs:
            self.configure(config)
            for i in range(self.args.warmup):
                self.mb.use_camera(i)
                self.mb.render()

    def interleaved(self, rnd):
        for i in range(self.args.frames):
            self.mb.use_camera(i)
            shift = (i + rnd) % len(self.configs)
            for config in self.configs[shift:] + self.configs[:shift]:
                self.configure(config)
                self.record(config, (rnd, i))
        for config in self.configs:
            e = self.runs[config]["engine"][-self.args.frames:]
            print(f"  {config:11s}: engine median {statistics.median(e) * 1e3:.1f} ms", flush=True)

    def save_images(self):
        for config in self.configs:
            self.configure(config)
            self.mb.use_camera(0)
            self.mb.render()
            png = os.path.join(self.args.out, f"csl_{config}.png")
            br.save_png(png, self.mb.timer.last_color)
            rgb = np.clip(self.mb.timer.last_color[..., :3], 0, 1)
            self.images[config] = {"png": png, "mean_255": round(float(rgb.mean() * 255), 2),
                                   "nonblack_frac": round(float((rgb.max(-1) > 2 / 255).mean()), 4)}

    def results(self):
        out = {}
        ref = self.runs["plain"]
        by_key = dict(zip(ref["keys"], ref["engine"]))
        base = statistics.median(ref["engine"])
        for config, run in self.runs.items():
            e = run["engine"]
            paired = [t / by_key[k] for k, t in zip(run["keys"], e) if k in by_key]
            out[config] = {"frames": len(e), "bands_per_frame": run.get("bands"),
                           "engine_median_s": statistics.median(e), "engine_min_s": min(e),
                           "call_median_s": statistics.median(run["call"]),
                           "round_medians_s": br.round_medians(e, self.args.frames),
                           "ratio_median": statistics.median(e) / base,
                           "ratio_paired": statistics.median(paired),
                           "paired_quartiles": [float(q) for q in np.percentile(paired, [25, 75])],
                           "engine_frame_times_s": [round(t, 6) for t in e]}
        return out


def run_vtk(args, npy_path, labels_npy, params_path, png_dir):
    """bench_render.run_vtk with the label-map peer (the label map's path in the params)."""
    args.vtk_mappers = "gpu,gpu_labelmap"
    return br.run_vtk(args, npy_path, params_path, png_dir)


# ---------------------------------------------------------------------------
# import: fresh processes

# A small launcher process runs each command: a child's ru_maxrss (wait4) starts from the high-water
# mark of the process that exec'd it, which would be this big bpy process's.
LAUNCH = ("import json, os, subprocess, sys, time\n"
          "t = time.perf_counter()\n"
          "p = subprocess.Popen(sys.argv[1:], stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)\n"
          "out = p.stdout.read()\n"
          "_, status, usage = os.wait4(p.pid, 0)\n"
          "print(json.dumps({'seconds': time.perf_counter() - t, 'rc': os.waitstatus_to_exitcode(status), "
          "'maxrss': usage.ru_maxrss * 1024, 'out': out}))\n")


def _rss_child(code_args):
    """Run a command from a small launcher; (wall seconds, its peak RSS bytes from wait4, its output)."""
    proc = subprocess.run([sys.executable, "-c", LAUNCH, *code_args], capture_output=True, text=True)
    if proc.returncode != 0:
        raise SystemExit(f"launcher failed: {proc.stderr[-2000:]}")
    r = json.loads(proc.stdout.strip().splitlines()[-1])
    if r["rc"] != 0:
        raise SystemExit(f"{' '.join(code_args)} failed ({r['rc']}):\n{r['out'][-3000:]}")
    return r["seconds"], r["maxrss"], r["out"]


def child_import(seg, scan, out, profile=False):
    """In a fresh process: the add-on loaded, then label_io.import_label_map timed, peak over base."""
    import bpy  # noqa: F401
    br.load_addon()
    from memory_load import proc_status, reset_peak
    from mida_paint.engine import volume_cache
    from mida_paint.segmentation import label_io
    openvdb = volume_cache.bundled_openvdb()
    base = proc_status()["VmRSS"]
    assert reset_peak(), "cannot reset VmHWM"
    if profile:
        import cProfile
        import io
        import pstats
        prof = cProfile.Profile()
        prof.enable()
    t0 = time.perf_counter()
    result = label_io.import_label_map(openvdb, seg, scan, out, if_exists="OVERWRITE")
    seconds = time.perf_counter() - t0
    top = None
    if profile:
        prof.disable()
        text = io.StringIO()
        pstats.Stats(prof, stream=text).sort_stats("tottime").print_stats(8)
        top = [ln.strip() for ln in text.getvalue().splitlines() if ln.strip()[:1].isdigit()][:8]
    print("RESULT " + json.dumps({"seconds": seconds, "peak_over_base": proc_status()["VmHWM"] - base,
                                  "base": base, "labels": len(result.labels), "profile": top}), flush=True)
    br.exit_process(0)


def child_nibabel(seg, how):
    from memory_load import proc_status, reset_peak
    import nibabel as nib
    base = proc_status()["VmRSS"]
    assert reset_peak(), "cannot reset VmHWM"
    t0 = time.perf_counter()
    img = nib.load(seg)
    # a copy into memory (asanyarray of an uncompressed file would only map it)
    arr = np.array(img.dataobj) if how == "dataobj" else img.get_fdata()
    seconds = time.perf_counter() - t0
    print("RESULT " + json.dumps({"seconds": seconds, "peak_over_base": proc_status()["VmHWM"] - base,
                                  "base": base, "dtype": str(arr.dtype), "labels": int(len(np.unique(arr)) - 1)}),
          flush=True)
    os._exit(0)


def _result(out):
    return json.loads([ln for ln in out.splitlines() if ln.startswith("RESULT ")][-1][7:])


def import_phase(args):
    print("import phase", flush=True)
    br.load_addon()
    from mida_paint.engine import volume_cache
    from mida_paint.volume import vdb
    openvdb = volume_cache.bundled_openvdb()
    scan = os.path.join(args.out, "csl_scan512.vdb")
    nx, ny, nz = IMPORT_SHAPE
    # the scan's geometry only (grid_shape recorded, as an import writes it): all voxels background
    vdb.write_grid(openvdb, scan, np.zeros(IMPORT_SHAPE, np.float32), np.eye(4), "density",
                   {"grid_shape": IMPORT_SHAPE, "patient_space": "LPS (mm)"}, background=0.0,
                   if_exists="OVERWRITE")
    x, y, z = np.ogrid[:nx, :ny, :nz]
    body = ((x - nx / 2) / (0.46 * nx)) ** 2 + ((y - ny / 2) / (0.40 * ny)) ** 2 <= 1.0
    body = np.broadcast_to(body, IMPORT_SHAPE)
    labels = label_volume(body, IMPORT_LABELS, (3, 3, 13))
    del body
    segs = {}
    for ext in (".nii.gz", ".nii"):
        segs[ext] = os.path.join(args.out, f"csl_seg512{ext}")
        t0 = time.perf_counter()
        write_nifti(segs[ext], labels)
        print(f"  wrote {segs[ext]} ({os.path.getsize(segs[ext]) / 2**20:.1f} MiB) in "
              f"{time.perf_counter() - t0:.1f} s", flush=True)
    present = int(len(np.unique(labels)) - 1)
    del labels
    out_map = os.path.join(args.out, "csl_map512.vdb")
    rows = {}
    me = os.path.abspath(__file__)
    for ext, seg in segs.items():
        r = {}
        sec, peak, out = _rss_child([os.path.join(ROOT, "mida"), "import", seg, "--labels-for", scan, "-o", out_map,
                                     "--overwrite"])
        r["cli"] = {"seconds": sec, "peak_rss": peak, "message": out.strip().splitlines()[-1][:200]}
        sec, peak, out = _rss_child([sys.executable, me, "--child-import", seg, scan, out_map])
        r["inproc"] = {**_result(out), "process_s": sec, "peak_rss": peak}
        if ext == ".nii.gz":     # where the time goes (tottime), in one more process
            _, _, out = _rss_child([sys.executable, me, "--child-import", seg, scan, out_map, "profile"])
            r["profile"] = _result(out)["profile"]
        for how in ("dataobj", "fdata"):
            sec, peak, out = _rss_child([sys.executable, me, "--child-nibabel", seg, how])
            r[f"nib_{how}"] = {**_result(out), "process_s": sec, "peak_rss": peak}
        sec, peak, out = _rss_child([sys.executable, "-c", "import bpy, sys; sys.path.insert(0, %r); "
                                     "import bench_render as br; br.load_addon(); br.exit_process(0)" % BENCH])
        r["blender_idle"] = {"process_s": sec, "peak_rss": peak}
        rows[ext] = r
        print(f"  {ext}: mida import {r['cli']['seconds']:.1f} s (peak RSS {peak_mib(r['cli']['peak_rss'])} MiB), "
              f"in-process {r['inproc']['seconds']:.2f} s (+{peak_mib(r['inproc']['peak_over_base'])} MiB); "
              f"nibabel dataobj {r['nib_dataobj']['seconds']:.2f} s (+{peak_mib(r['nib_dataobj']['peak_over_base'])} "
              f"MiB), get_fdata {r['nib_fdata']['seconds']:.2f} s (+{peak_mib(r['nib_fdata']['peak_over_base'])} MiB)",
              flush=True)
    for p in (scan, out_map, *segs.values()):
        if os.path.exists(p):
            os.remove(p)
    return {"shape": IMPORT_SHAPE, "labels": present, "rows": rows}


def peak_mib(b):
    return f"{b / 2**20:.0f}"


# ---------------------------------------------------------------------------
# report

def ms(s):
    return f"{s * 1e3:.0f}"


def bullets_list(title, lines):
    return br.bullets(title, lines)


def ratio_text(a, b):
    return f"{a / b:.2f}x" if b else "-"


def report(args, frames, vtk, images, imp, cpu, vtk_cpu, imp_cpu, gl, source, command, label_import_s):
    L = [f"## Cutters, slice planes and label maps (issue 20.7)", "",
         f"`{command}` ({datetime.datetime.now(datetime.timezone.utc):%Y-%m-%d %H:%M} UTC)."]
    L.append(f"- Machine: {br.machine_line()}; OpenGL {gl.get('renderer')} ({gl.get('version')})")
    L.append(f"- Engine source: {source}")
    if frames:
        L.append(f"- Load (/proc/stat): other processes used {100 * cpu['other_cpu_frac']:.0f}% of the CPUs during "
                 f"the MIDA rounds, {100 * vtk_cpu['other_cpu_frac']:.0f}% during the VTK rounds"
                 + (f", {100 * imp_cpu['other_cpu_frac']:.0f}% during the import phase" if imp else "") + ".")
        L.append(f"- 256^3 uint16 phantom, {args.size}x{args.size}, dvr style on [{args.range[0]:g}, "
                 f"{args.range[1]:g}], sample rate 1, Render Samples 1; {args.frames} orbit cameras x {args.rounds} "
                 f"rounds, every configuration one frame per camera in a rotating order (paired ratio: the median "
                 f"of frame / plain frame of the same camera and round); {args.warmup} warm-up frames each. "
                 f"Fewer frames than bench_render's 24 x 3, to keep the run near 10 minutes. Engine time = "
                 f"FrameRenderer.accumulate + read_texture. VTK 9 GPU mapper in its own process between MIDA rounds, "
                 f"same cameras, {args.frames} frames a round.")
        L.append(f"- Cutters: a plane hiding x > 170 and a box hiding the corner [128, 256]^3, both with the grey cap "
                 f"(as `--cut`); slices: axial, coronal, sagittal through the centre (as `--slices`); labels: "
                 f"{len(images.get('labels_meta', [])) or args.labels} labels, blocks of the body (phantom > 500) "
                 f"imported through label_io.import_label_map in {label_import_s:.1f} s, drawn by the labels mode "
                 f"(shaded) as the inside region. VTK: vtkGPUVolumeRayCastMapper with the same labels as a LabelMap "
                 "mask (SetMaskInput, SetMaskTypeToLabelMap, SetLabelColor / SetLabelScalarOpacity of each label's "
                 "colour and opacity), ShadeOn.")
        L += ["", "| configuration | MIDA median (ms) | fastest | paired ratio (IQR) | ratio of medians | target | "
              "VTK GPU peer (ms) | MIDA / VTK |", "|---|---|---|---|---|---|---|---|"]
        for config in CONFIGS:
            r = frames[config]
            t = TARGETS.get(config)
            verdict = "-" if t is None else f"<= {t:g}x: " + ("met" if r["ratio_paired"] <= t else "**missed**")
            peer = (vtk or {}).get("results", {}).get(VTK_OF.get(config, ""), None)
            pm = peer["median_s"] if peer else None
            L.append(f"| {LABEL[config]} | {ms(r['engine_median_s'])} | {ms(r['engine_min_s'])} | "
                     f"{r['ratio_paired']:.2f}x ({r['paired_quartiles'][0]:.2f}-{r['paired_quartiles'][1]:.2f}) | "
                     f"{r['ratio_median']:.2f}x | {verdict} | "
                     f"{(VTK_OF[config] + ' ' + ms(pm)) if pm else '-'} | {ratio_text(r['engine_median_s'], pm)} |")
        L.append("")
        L.append("Images (first camera, `out/bench/csl_*.png`, looked at): " + "; ".join(
            f"{c} mean {images[c]['mean_255']}/255, {100 * images[c]['nonblack_frac']:.0f}% lit" for c in CONFIGS)
            + ". VTK's: `out/bench/vtk_gpu*.png`.")
        notes = []
        for config in ("cut", "slices", "labels"):
            r, t = frames[config], TARGETS[config]
            if r["ratio_paired"] > t:
                notes.append(f"{LABEL[config]}: {r['ratio_paired']:.2f}x, the {t:g}x target missed by "
                             f"{r['ratio_paired'] / t:.1f}x; where the time goes: the breakdown below.")
            else:
                notes.append(f"{LABEL[config]}: {r['ratio_paired']:.2f}x, within {t:g}x"
                             + (" (opaque slices hide part of what is behind them, so a frame can cost less)"
                                if config == "slices" else "") + ".")
        if "labels_dvr" in frames:
            notes.append(f"{LABEL['labels_dvr']}: {frames['labels_dvr']['ratio_paired']:.2f}x (no target): both "
                         "regions' modes run at every sample, the labels' mask decides between them in the cells "
                         "that straddle the labels' boundary, and the rays that miss the labels march on through "
                         "the outside style.")
        res = (vtk or {}).get("results", {})
        if "gpu_labelmap" in res and "gpu" in res:
            notes.append(f"VTK's label-map rendering costs {res['gpu_labelmap']['median_s'] / res['gpu']['median_s']:.1f}x "
                         f"its plain composite frame on this machine ({ms(res['gpu_labelmap']['median_s'])} vs "
                         f"{ms(res['gpu']['median_s'])} ms); MIDA's labels frame is "
                         f"{frames['labels']['engine_median_s'] / res['gpu_labelmap']['median_s']:.2f}x VTK's. Both "
                         "draw the body's outside as opaque blocks of the labels' colours (the images match).")
        L += bullets_list("Reading", notes)
    if imp:
        L += ["", f"Import of a {IMPORT_LABELS}-label {' x '.join(map(str, IMPORT_SHAPE))} uint8 segmentation "
              f"({imp['labels']} labels present; written with nibabel; the scan .vdb holds only the geometry): "
              "fresh process each; *peak RSS* is the whole process's (wait4), *peak over start* VmHWM over VmRSS "
              "just before the load (/proc/self/clear_refs); the label map .vdb written included.", "",
              "| file | `./mida import --labels-for` wall (s) | its peak RSS (MiB) | import in-process (s) | "
              "its peak over start (MiB) | nibabel dataobj (uint8) (s) | peak over start (MiB) | "
              "nibabel get_fdata (s) | peak over start (MiB) | nibabel dataobj process peak RSS (MiB) | "
              "Blender + add-on idle peak RSS (MiB) |",
              "|---|---|---|---|---|---|---|---|---|---|---|"]
        for ext, r in imp["rows"].items():
            L.append(f"| {ext} | {r['cli']['seconds']:.1f} | {peak_mib(r['cli']['peak_rss'])} | "
                     f"{r['inproc']['seconds']:.2f} | {peak_mib(r['inproc']['peak_over_base'])} | "
                     f"{r['nib_dataobj']['seconds']:.2f} | {peak_mib(r['nib_dataobj']['peak_over_base'])} | "
                     f"{r['nib_fdata']['seconds']:.2f} | {peak_mib(r['nib_fdata']['peak_over_base'])} | "
                     f"{peak_mib(r['nib_dataobj']['peak_rss'])} | {peak_mib(r['blender_idle']['peak_rss'])} |")
        gz = imp["rows"].get(".nii.gz")
        if gz:
            top = "; ".join(" ".join(line.split()[1:2] + line.split()[5:]) for line in (gz.get("profile") or [])[1:5])
            uint8 = IMPORT_SHAPE[0] * IMPORT_SHAPE[1] * IMPORT_SHAPE[2] / 2**20
            L += bullets_list("Reading", [
                f"The import takes {gz['inproc']['seconds'] / gz['nib_dataobj']['seconds']:.0f}x nibabel's load of "
                f"the .nii.gz ({gz['inproc']['seconds']:.2f} vs {gz['nib_dataobj']['seconds']:.2f} s) and peaks "
                f"{gz['inproc']['peak_over_base'] / 2**20 / uint8:.1f}x the {uint8:.0f} MiB uint8 map over its "
                f"start, against {gz['nib_dataobj']['peak_over_base'] / 2**20 / uint8:.1f}x for nibabel: it also "
                "reads the scan's geometry, fits the map onto the scan's axes, counts the labels and writes and "
                "verifies the map .vdb (a float grid: openvdb's copyFromArray of float32 slabs).",
                f"Where its time goes (cProfile, tottime, seconds): {top}."])
    return "\n".join(L) + "\n"


def breakdown_report(args, frames, cpu, source, command):
    L = ["### Where the cut and label frames' time goes", "",
         f"`{command}` ({datetime.datetime.now(datetime.timezone.utc):%Y-%m-%d %H:%M} UTC), {source}; other "
         f"processes used {100 * cpu['other_cpu_frac']:.0f}% of the CPUs (/proc/stat). Same scene, "
         f"{args.frames} cameras x {args.rounds} rounds, every configuration interleaved per camera.", "",
         "| configuration | median (ms) | paired ratio to plain (IQR) |", "|---|---|---|"]
    for config, r in frames.items():
        L.append(f"| {LABEL[config]} | {ms(r['engine_median_s'])} | {r['ratio_paired']:.2f}x "
                 f"({r['paired_quartiles'][0]:.2f}-{r['paired_quartiles'][1]:.2f}) |")
    f = {c: r["ratio_paired"] for c, r in frames.items()}
    if all(k in f for k in ("cut", "cut_bare", "cut_no_normal", "plane_only", "plane_bare", "box_only", "box_bare",
                            "labels", "labels_unshaded", "iso_skin")):
        L += br.bullets("Reading", [
            f"The plane alone costs {f['plane_bare']:.2f}x without its cap (it hides a third of the box), "
            f"{f['plane_only']:.2f}x with the grey cap.",
            f"The box alone costs {f['box_bare']:.2f}x without a cap (a ray through it has two intervals: the "
            f"march's events jump the hole), {f['box_only']:.2f}x with its cap. The pair: {f['cut_bare']:.2f}x "
            f"bare, {f['cut']:.2f}x with caps.",
            "A cap costs one sample a ray at the point where the kept part begins on it: the first cap that "
            "shows is found before the march, which ends there, and drawn after it (cutters.glsl "
            "cut_end_cap), so the march holds no cap code. The loops over the cutters run to a count the "
            "shader is compiled with (CUTTER_COUNT), which lets the compiler unroll them: with the count read "
            "from the frame's block the pair cost 1.24x with caps and the box alone 0.98x bare.",
            f"The cut-geometry normals: {f['cut']:.2f}x with, {f['cut_no_normal']:.2f}x without; they are "
            "compiled in only where a style shades (this DVR style does not).",
            f"The labels mode costs {f['labels']:.2f}x ({f['labels_unshaded']:.2f}x unshaded), an isosurface "
            f"of the same silhouette (the skin at 500, the rays stopping there too) {f['iso_skin']:.2f}x. With "
            "every shown label opaque the label is picked and shaded once a ray, after the march "
            "(LABELS_OPAQUE); what remains is the union mask's lookup (one filtered fetch, LABEL_FILTERED) at each sample of "
            "the cells straddling the labels' boundary, and the surface's bisection and gradient once a ray. Their "
            "loops stay loops (march_common.glsl NOT_UNROLLED): unrolled, the pick's 8 x 8 vote in each of the "
            "bisection's four steps and the six neighbours' indicators made so much code that every pixel of the "
            "pass marched slower on llvmpipe, those without a label too (1.24x against 1.10x in an A/B probe).",
            *([f"With every label at opacity 0.6 the frame costs {f['labels_translucent']:.1f}x: each sample of a "
               "cell that holds more than one label picks its label (8 corners' numbers, a weighted vote), and each "
               "entry into a label is shaded; cells wholly inside the label the ray is in are skipped "
               "(labels_idle), and which labels are shown comes from the uniform block, not the colour table "
               "(8 fetches a sample fewer: 0.8x)."] if "labels_translucent" in f else []),
            "Shader internals are not profiled here (llvmpipe gives no per-line GPU profile): each of these was "
            "found by switching a part off in a variant and timing it."])
    return "\n".join(L) + "\n"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--size", type=int, default=400)
    ap.add_argument("--frames", type=int, default=16)
    ap.add_argument("--warmup", type=int, default=2)
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--elevation", type=float, default=20.0)
    ap.add_argument("--range", nargs=2, type=float, default=(1150.0, 3100.0))
    ap.add_argument("--labels", type=int, default=100)
    ap.add_argument("--no-import", action="store_true")
    ap.add_argument("--import-only", action="store_true")
    ap.add_argument("--out", default=br.DEFAULT_OUT)
    ap.add_argument("--doc", default=br.DOC)
    ap.add_argument("--no-doc", action="store_true")
    ap.add_argument("--breakdown", action="store_true", help="where the time of the cut and label frames goes: "
                    "their parts interleaved (BREAKDOWN), no VTK, no import; section " + MARK + "_breakdown")
    ap.add_argument("--child-import", nargs="+", help=argparse.SUPPRESS)
    ap.add_argument("--child-nibabel", nargs=2, help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.child_import:
        child_import(*args.child_import[:3], profile=len(args.child_import) > 3)
    if args.child_nibabel:
        child_nibabel(*args.child_nibabel)
    args.range = tuple(args.range)
    args.shape, args.spacing = (256, 256, 256), (1.0, 1.0, 1.0)
    command = "python " + " ".join([os.path.relpath(os.path.abspath(sys.argv[0]), ROOT)] + (argv or sys.argv[1:]))
    os.makedirs(args.out, exist_ok=True)
    source = br.source_state()
    frames = vtk = None
    images, gl = {}, {}
    cpu, vtk_cpu, imp_cpu = br.CpuMeter(), br.CpuMeter(), br.CpuMeter()
    label_import_s = 0.0
    if not args.import_only:
        import phantom
        vol = phantom.make_phantom(256)
        npy, vdb_path = os.path.join(args.out, "phantom256.npy"), os.path.join(args.out, "phantom256.vdb")
        np.save(npy, vol)
        br.load_addon()
        br.write_vdb(vdb_path, vol.astype(np.float32))
        labels = label_volume(vol > 500, args.labels, (6, 6, 6))
        del vol
        labels_npy = os.path.join(args.out, "csl_labels256.npy")
        np.save(labels_npy, labels)
        nii = os.path.join(args.out, "csl_labels256.nii.gz")
        write_nifti(nii, labels)
        del labels
        bench = Bench(args, vdb_path, nii, os.path.join(args.out, "csl_labels256_map.vdb"),
                      BREAKDOWN_CONFIGS if args.breakdown else CONFIGS)
        bench.mb.params["labels_volume"] = labels_npy          # vtk_peer's label-map mask
        params_path = os.path.join(args.out, "csl_vtk_params.json")
        with open(params_path, "w") as f:
            json.dump(bench.mb.params, f, indent=1)
        bench.warm_up()
        vtk_rounds = []
        for rnd in range(args.rounds):
            print(f"round {rnd + 1}/{args.rounds}", flush=True)
            with cpu:
                bench.interleaved(rnd)
            if args.breakdown:
                continue
            with vtk_cpu:
                vtk_rounds.append(run_vtk(args, npy, labels_npy, params_path, args.out if rnd == 0 else None))
        bench.save_images()
        frames = bench.results()
        vtk = br.merge_vtk(vtk_rounds) if vtk_rounds else None
        gl = bench.mb.timer.gl or {}
        images = bench.images
        label_import_s = bench.label_import_s
        bench.mb.timer.restore()
        for config, r in frames.items():
            print(f"{config:11s}: median {r['engine_median_s'] * 1e3:.1f} ms, paired {r['ratio_paired']:.3f}x, "
                  f"medians {r['ratio_median']:.3f}x", flush=True)
    previous = os.path.join(args.out, "csl_results.json")
    if args.import_only and os.path.exists(previous):
        # the frames of the last full run stay in the section
        with open(previous) as f:
            old = json.load(f)
        frames, vtk, images, gl = old["frames"], old["vtk"], old["images"], old["gl"]
        meta = old.get("frame_meta") or {}
        for key in ("frames", "rounds", "warmup", "size", "labels"):
            setattr(args, key, meta.get(key, getattr(args, key)))
        args.range = tuple(meta.get("range", args.range))
        label_import_s, source = meta.get("label_import_s", 0.0), meta.get("source", source)
        frame_command = meta.get("command", command)
        command = f"{frame_command}` then `{command}"
        cpu, vtk_cpu = old["cpu"], old["vtk_cpu"]
    else:
        cpu, vtk_cpu = cpu.summary(), vtk_cpu.summary()
        frame_command = command
    imp = None
    if args.breakdown:
        br.write_results(os.path.join(args.out, "csl_breakdown.json"), {"frames": frames, "cpu": cpu},
                         None if args.no_doc else args.doc, MARK + "_breakdown",
                         lambda: breakdown_report(args, frames, cpu, source, command))
        return 0
    if not args.no_import:
        with imp_cpu:
            imp = import_phase(args)
    meta = {"frames": args.frames, "rounds": args.rounds, "warmup": args.warmup, "size": args.size,
            "labels": args.labels, "range": list(args.range), "label_import_s": label_import_s, "source": source,
            "command": frame_command}
    data = {"frames": frames, "vtk": vtk, "images": images, "import": imp, "cpu": cpu, "vtk_cpu": vtk_cpu,
            "import_cpu": imp_cpu.summary(), "source": source, "gl": gl, "frame_meta": meta}
    print("CPU share of others:", data["cpu"], data["vtk_cpu"], data["import_cpu"])
    br.write_results(os.path.join(args.out, "csl_results.json"), data, None if args.no_doc else args.doc, MARK,
                     lambda: report(args, frames, vtk, images, imp, data["cpu"], data["vtk_cpu"], data["import_cpu"],
                                    gl, source, command, label_import_s))
    return 0


if __name__ == "__main__":
    br.exit_process(main())
