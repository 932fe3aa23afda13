"""Grow and extract bone inside an envelope: MIDA Paint's label operators against
threshold-and-mesh peers on the same array in the same run.

    .venv/bin/python bench/bench_segment.py [--n 512] [--slices 130] [--rounds 5]
        [--peer-site DIR] [--still] [--no-doc] [--source-note TEXT]

Volume: the CT-like phantom of bench/phantom.py at n^3, the `--slices` k-planes through the rib
cage and spine (512 x 512 x 130 by default), spacing 0.7 x 0.7 x 2.0 mm. No public CT of that size
can be fetched on this machine; the phantom has the structures that matter here (ribs joined to a
vertebral column, bone 1900-2500 with marrow 1250-1300, contrast vessels 3000).
Envelope: one ball around the spine; seed: a cortical voxel of a vertebra; range: bone, 1700-2600.

Ours, through the operators a user runs (median of --rounds):
- `mida.grow_label`: the envelope on the voxels, the grow (6-connected), the label .vdb written and verified;
- `mida.extract_mesh`: the label read back, openvdb's volumeToMesh on the data at the range's low
  value cut to the label, the Blender mesh and material;
and their bpy-free cores (segmentation.grow.grow, segmentation.surface.extract).
Peers (scipy and scikit-image, from --peer-site, e.g. `pip install --target DIR scikit-image`):
- threshold-and-mesh: the array thresholded to the range inside the envelope, then
  skimage.measure.marching_cubes at 0.5 (no connectivity: every bone in the envelope);
- grow peer: scipy.ndimage.label (6-connected) of the same thresholded array and the seed's component
  (its voxel count must equal ours), then marching_cubes of that component.
--still renders the extracted mesh in EEVEE next to the MIDA render of the same view (out/bench/segment_*.png).
Writes the <!-- bench_segment --> section of docs/benchmarks.md unless --no-doc.
"""

import argparse
import datetime
import os
import statistics
import sys
import time

import numpy as np

BENCH = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(BENCH)
sys.path.insert(0, BENCH)
import bench_render as br  # noqa: E402
import phantom  # noqa: E402

MARK = "bench_segment"
OUT = os.path.join(ROOT, "out", "bench")
SPACING = (0.7, 0.7, 2.0)
RANGE = (1700.0, 2600.0)
ENVELOPE = 0.45          # the envelope ball's radius, a fraction of the volume's half-width


def median_time(fn, rounds):
    times = []
    result = None
    for _ in range(rounds):
        t = time.perf_counter()
        result = fn()
        times.append(time.perf_counter() - t)
    return statistics.median(times), times, result


def make_volume(n, slices):
    vol = phantom.make_phantom(n)
    k0 = int(round((-0.1 + 1.0) / 2.0 * n))      # from z = -0.1 up: ribs, spine, vessels
    values = np.ascontiguousarray(vol[:, :, k0:k0 + slices], dtype=np.float32)
    del vol
    return values


def seed_index(values, n):
    """A cortical voxel of the vertebral column (x = 0.075, y = -0.4 in the phantom's frame)."""
    target = np.array([(0.075 + 1) / 2 * n - 0.5, (-0.4 + 1) / 2 * n - 0.5, values.shape[2] / 2])
    lo = np.maximum(target.astype(int) - 12, 0)
    block = values[lo[0]:lo[0] + 25, lo[1]:lo[1] + 25, lo[2]:lo[2] + 25]
    cand = np.argwhere((block >= RANGE[0]) & (block <= RANGE[1])) + lo
    return cand[np.argmin(np.linalg.norm(cand - target, axis=1))]


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--n", type=int, default=512)
    ap.add_argument("--slices", type=int, default=130)
    ap.add_argument("--rounds", type=int, default=5)
    ap.add_argument("--peer-site", default="", help="folder holding scipy and scikit-image (pip --target)")
    ap.add_argument("--still", action="store_true", help="EEVEE still of the mesh and the MIDA render")
    ap.add_argument("--still-size", type=int, default=320)
    ap.add_argument("--no-doc", action="store_true")
    ap.add_argument("--source-note", default="", help="where the engine came from, if not this checkout")
    args = ap.parse_args(argv)
    if args.peer_site:
        sys.path.append(args.peer_site)       # after the venv's own numpy
    br.load_addon()
    import bpy
    from mathutils import Vector
    from mida_paint.engine import volume_cache
    from mida_paint.envelope import field
    from mida_paint.operators import cli, envelope_ops, label_ops
    from mida_paint.segmentation import envelope_mask, grow, surface
    from mida_paint.volume import vdb

    os.makedirs(OUT, exist_ok=True)
    t = time.perf_counter()
    values = make_volume(args.n, args.slices)
    print(f"phantom {values.shape} in {time.perf_counter() - t:.1f} s")
    work = os.path.join(OUT, "segment")
    os.makedirs(work, exist_ok=True)
    for name in os.listdir(work):
        os.remove(os.path.join(work, name))
    path = os.path.join(work, "ct.vdb")
    vdb.write_dense(volume_cache.bundled_openvdb(), path, values, SPACING, background=float(values.min()))
    obj = cli.new_volume_scene(path)
    bpy.ops.wm.save_as_mainfile(filepath=os.path.join(work, "segment.blend"))
    obj.data.filepath = "//ct.vdb"
    for style in (obj.data.mida.outside, obj.data.mida.inside):
        style.range_low, style.range_high = RANGE
    # outside the envelope nothing (an empty range): the MIDA still shows what the mesh shows
    obj.data.mida.outside.range_low = obj.data.mida.outside.range_high = 0.0
    obj.data.mida.ranges_initialized = True
    bpy.context.view_layer.objects.active = obj
    entry, index_to_world = label_ops.volume_data(obj)
    shift = np.linalg.inv(entry.grid.index_to_object) @ np.diag([*SPACING, 1.0])   # file index -> dense index
    seed_file = seed_index(values, args.n)
    seed_world = index_to_world[:3, :3] @ (shift[:3, :3] @ seed_file + shift[:3, 3]) + index_to_world[:3, 3]
    # the envelope: one ball around the spine, enclosing 0.2 of the half-width
    centre_file = np.array([(0 + 1) / 2 * args.n - 0.5, (-0.4 + 1) / 2 * args.n - 0.5, args.slices / 2])
    centre_world = index_to_world[:3, :3] @ (shift[:3, :3] @ centre_file + shift[:3, 3]) + index_to_world[:3, 3]
    env = envelope_ops.ensure_envelope(obj)
    bpy.context.view_layer.update()
    ball = env.data.elements.new(type='BALL')
    ball.co = env.matrix_world.inverted() @ Vector(centre_world)
    enclosed = ENVELOPE * args.n / 2 * SPACING[0]          # mm: the envelope's space is the volume's object space
    ball.radius = field.element_radius(enclosed, env.data.threshold, ball.stiffness)
    bpy.context.view_layer.update()

    results = {"shape": values.shape, "seed": seed_file.tolist(), "range": RANGE}

    def grow_op():
        for i in range(len(obj.data.mida.labels)):
            bpy.ops.mida.remove_label(label_index=0, delete_file=True)
        assert bpy.ops.mida.grow_label(location=tuple(seed_world), label_name="Bone") == {'FINISHED'}
    results["op_grow"], results["op_grow_all"], _ = median_time(grow_op, args.rounds)
    label = obj.data.mida.labels[0]
    results["voxels"] = label.voxel_count

    def extract_op():
        for o in [o for o in bpy.data.objects if o.type == 'MESH']:
            bpy.data.meshes.remove(o.data)
        assert bpy.ops.mida.extract_mesh(source='LABEL', label_index=0) == {'FINISHED'}
    results["op_extract"], results["op_extract_all"], _ = median_time(extract_op, args.rounds)
    mesh_obj = next(o for o in bpy.data.objects if o.type == 'MESH')
    results["faces"] = len(mesh_obj.data.polygons)

    # the cores, and the thresholded array the peers get
    elements = label_ops.envelope_data.family_elements(env, bpy.data.objects)
    threshold = float(env.data.threshold)
    box_lo, box_hi = envelope_mask.reach_box(elements, index_to_world, entry.grid.shape)
    sl = tuple(slice(a, b + 1) for a, b in zip(box_lo, box_hi))
    in_range = (entry.grid.values[sl] >= RANGE[0]) & (entry.grid.values[sl] <= RANGE[1])
    results["core_envelope"], _, _ = median_time(
        lambda: envelope_mask.restrict(elements, threshold, index_to_world, in_range.copy(), np.array(box_lo)),
        args.rounds)
    results["in_range_voxels"] = int(in_range.sum())
    # the peers get the envelope on every voxel of its box, computed once (not timed)
    results["core_envelope_all"], _, (_, _, enclosed_mask) = median_time(
        lambda: envelope_mask.inside_mask(elements, threshold, index_to_world, entry.grid.shape), 1)
    dense_seed = np.linalg.inv(index_to_world) @ np.append(seed_world, 1.0)
    results["core_grow"], _, grown = median_time(
        lambda: grow.grow(entry.grid.values, dense_seed[:3], *RANGE, 6, inside_box=(box_lo, box_hi),
                          restrict=lambda c, lo: envelope_mask.restrict(elements, threshold, index_to_world, c, lo)),
        args.rounds)
    results["core_grow_no_envelope"], _, leak = median_time(
        lambda: grow.grow(entry.grid.values, dense_seed[:3], *RANGE, 6), args.rounds)
    results["voxels_no_envelope"] = leak.count
    del leak
    openvdb = volume_cache.bundled_openvdb()
    results["core_extract"], _, (verts, tris) = median_time(
        lambda: surface.extract(openvdb, grown.mask, grown.box_lo, grown.box_hi, entry.grid.index_to_object,
                                entry.grid.values, RANGE[0]), args.rounds)
    results["core_extract_mask"], _, (mverts, mtris) = median_time(
        lambda: surface.extract(openvdb, grown.mask, grown.box_lo, grown.box_hi, entry.grid.index_to_object,
                                source="MASK"), args.rounds)
    results["mask_faces"] = len(mtris)
    results["area_mm2"] = surface.area(verts, tris)
    results["volume_mm3"] = surface.enclosed_volume(verts, tris)
    try:
        import scipy
        import skimage
        from scipy import ndimage
        from skimage import measure
    except ImportError as exc:
        print(f"peers not available ({exc}); pass --peer-site")
        results["peers"] = None
    else:
        results["peers"] = f"scipy {scipy.__version__}, scikit-image {skimage.__version__}"
        block = entry.grid.values[sl]
        local_seed = tuple(int(round(x)) - b for x, b in zip(dense_seed[:3], box_lo))

        def threshold_and_mesh():
            thresholded = (block >= RANGE[0]) & (block <= RANGE[1]) & enclosed_mask
            return thresholded, measure.marching_cubes(np.pad(thresholded, 1).astype(np.float32), 0.5)
        results["peer_threshold_mesh"], _, (thresholded, mc) = median_time(threshold_and_mesh, args.rounds)
        results["peer_threshold_voxels"] = int(thresholded.sum())
        results["peer_threshold_faces"] = len(mc[1])

        def label_and_mesh():
            thr = (block >= RANGE[0]) & (block <= RANGE[1]) & enclosed_mask
            labels, _ = ndimage.label(thr)            # 6-connected (the default structure)
            component = labels == labels[grown.seed[0] - box_lo[0], grown.seed[1] - box_lo[1],
                                          grown.seed[2] - box_lo[2]]
            return component, measure.marching_cubes(np.pad(component, 1).astype(np.float32), 0.5)
        results["peer_label_mesh"], _, (component, mc2) = median_time(label_and_mesh, args.rounds)
        t = time.perf_counter()
        thr = (block >= RANGE[0]) & (block <= RANGE[1]) & enclosed_mask
        labels, _ = ndimage.label(thr)
        results["peer_label_only"] = time.perf_counter() - t
        results["peer_label_voxels"] = int(component.sum())
        results["peer_label_faces"] = len(mc2[1])
        results["same_voxels"] = bool(np.array_equal(component, grown.mask[sl]))
        del local_seed
    print({k: v for k, v in results.items() if not k.endswith("_all")})

    if args.still:
        still(args, obj, mesh_obj, results, entry, grown)
    if not args.no_doc:
        br.update_doc_section(br.DOC, MARK, report(args, results))
        print("updated docs/benchmarks.md")
    br.exit_process(0)


def still(args, obj, mesh_obj, results, entry, grown):
    """EEVEE still of the mesh beside the MIDA render of the same view, framing the label's box;
    both and the pair side by side (segment_side.png) in out/bench."""
    import bpy
    scene = bpy.context.scene
    from mida_paint.operators import cli
    margin = 6
    box_index = entry.grid.index_to_object.copy()
    box_index[:3, 3] += box_index[:3, :3] @ (np.array(grown.box_lo) - margin)
    box_shape = tuple(int(b - a + 1 + 2 * margin) for a, b in zip(grown.box_lo, grown.box_hi))
    cli.place_orbit_camera(obj, azimuth=200.0, elevation=20.0, box=(box_index, box_shape))
    scene.render.resolution_x = scene.render.resolution_y = args.still_size
    scene.render.resolution_percentage = 100
    mesh_obj.hide_render = True
    scene.render.engine = 'MIDA'
    scene.mida.render_samples = 1  # one jittered sample a pixel, as the figures in docs/benchmarks.md were measured
    scene.render.filepath = os.path.join(OUT, "segment_mida.png")
    t = time.perf_counter()
    bpy.ops.render.render(write_still=True)
    results["still_mida"] = time.perf_counter() - t
    mesh_obj.hide_render = False
    obj.hide_render = True
    for o in obj.children:
        o.hide_render = True          # the envelope MetaBall: EEVEE would draw its tessellation
    sun = bpy.data.objects.new("Sun", bpy.data.lights.new("Sun", 'SUN'))
    sun.data.energy = 3.0
    sun.rotation_euler = scene.camera.rotation_euler
    scene.collection.objects.link(sun)
    scene.world = bpy.data.worlds.new("World")
    scene.world.color = (0.2, 0.2, 0.2)
    scene.render.engine = 'BLENDER_EEVEE'
    scene.eevee.taa_render_samples = 4
    scene.render.film_transparent = True
    scene.render.filepath = os.path.join(OUT, "segment_eevee.png")
    t = time.perf_counter()
    bpy.ops.render.render(write_still=True)
    results["still_eevee"] = time.perf_counter() - t
    pair = []
    for name in ("segment_mida.png", "segment_eevee.png"):
        image = bpy.data.images.load(os.path.join(OUT, name))
        rgba = np.array(image.pixels[:], np.float32).reshape(image.size[1], image.size[0], 4)
        pair.append(rgba[..., :3] * rgba[..., 3:] + (1 - rgba[..., 3:]) * 0.05)   # over a dark grey
        bpy.data.images.remove(image)
    side = np.concatenate(pair, axis=1)
    h, w = side.shape[:2]
    image = bpy.data.images.new("segment_side", w, h)
    image.pixels[:] = np.concatenate([side, np.ones((h, w, 1), np.float32)], axis=2).ravel()
    image.filepath_raw = os.path.join(OUT, "segment_side.png")
    image.file_format = 'PNG'
    image.save()


def report(args, r):
    s = lambda x: f"{x:.2f}"      # noqa: E731
    lines = [
        "## Segmentation: grow and extract bone inside an envelope (`bench/bench_segment.py`)",
        "",
        f"- Date: {datetime.datetime.now(datetime.timezone.utc):%Y-%m-%d %H:%M} UTC",
        f"- Machine: {br.machine_line()}",
        f"- Engine source: {args.source_note or br.source_state()}",
        f"- Command: `python bench/bench_segment.py --n {args.n} --slices {args.slices} --rounds {args.rounds}"
        f"{' --peer-site DIR' if args.peer_site else ''}{' --still' if args.still else ''}`",
        f"- Volume: bench/phantom.py's CT-like phantom ({args.n}^3), {args.slices} k-planes through the rib cage "
        f"and spine: {' x '.join(map(str, r['shape']))} float32, spacing {' x '.join(map(str, SPACING))} mm. "
        "Not a real CT: none of that size can be fetched on this machine (see the script's docstring).",
        f"- Task: bone ({RANGE[0]:g}-{RANGE[1]:g}) connected to a vertebra, inside one envelope ball around the "
        f"spine (radius {ENVELOPE:g} of the half-width; the ribs are joined to the vertebrae, so the envelope is "
        "what stops the grow); 6-connectivity.",
        f"- Result: {r['voxels']:,} voxels; mesh {r['faces']:,} triangles (data isosurface at {RANGE[0]:g}), "
        f"area {r['area_mm2'] / 100:.0f} cm², enclosed volume {r['volume_mm3'] / 1000:.1f} cm³.",
        f"- Medians of {args.rounds} rounds, seconds. The 2 CPUs were shared with other work: runs differ by up to "
        "2x in a step; compare the ratios of one run.",
        "",
        "| step | ours | peer | ratio (ours / peer) |",
        "|---|---:|---:|---:|",
        f"| grow: `mida.grow_label` (envelope at the candidates + grow + label .vdb written, verified) | {s(r['op_grow'])} | | |",
        f"| - of which the envelope at the {r['in_range_voxels']:,} in-range voxels of its box "
        f"(`envelope_mask.restrict`) | {s(r['core_envelope'])} | | |",
        f"| - (the envelope at every voxel of its box, `inside_mask`, once: the peers' input, not timed for them) | "
        f"{s(r['core_envelope_all'])} | | |",
        f"| - the same grow without the envelope: {r['voxels_no_envelope']:,} voxels (the leak) | "
        f"{s(r['core_grow_no_envelope'])} | | |",
        f"| - grow with the envelope (`segmentation.grow.grow`) vs scipy.ndimage.label of the thresholded "
        f"array inside the envelope | {s(r['core_grow'])} | "
        f"{s(r['peer_label_only']) if r.get('peers') else 'n/a'} | "
        f"{s(r['core_grow'] / r['peer_label_only']) if r.get('peers') else ''} |",
        f"| extract: `mida.extract_mesh` (label read, volumeToMesh, Blender mesh + material) | {s(r['op_extract'])} | | |",
        f"| - mesh of the mask: openvdb volumeToMesh vs skimage marching_cubes (same mask) | "
        f"{s(r['core_extract_mask'])} | "
        f"{s(r['peer_label_mesh'] - r['peer_label_only']) if r.get('peers') else 'n/a'} | "
        f"{s(r['core_extract_mask'] / (r['peer_label_mesh'] - r['peer_label_only'])) if r.get('peers') else ''} |",
        f"| - mesh of the data cut to the label (`surface.extract`, 'DATA') | {s(r['core_extract'])} | | |",
    ]
    if r.get("peers"):
        ours = r["op_grow"] + r["op_extract"]
        lines += [
            f"| **grow + extract** (operators) vs **threshold + marching cubes** | **{s(ours)}** | "
            f"**{s(r['peer_threshold_mesh'])}** | **{s(ours / r['peer_threshold_mesh'])}** |",
            f"| grow + extract (operators) vs threshold + scipy label + marching cubes | {s(ours)} | "
            f"{s(r['peer_label_mesh'])} | {s(ours / r['peer_label_mesh'])} |",
            "",
            f"Peers: {r['peers']} (pip, `--target`, beside the venv's numpy). Threshold-and-mesh keeps every bone "
            f"voxel in the envelope ({r['peer_threshold_voxels']:,} voxels, {r['peer_threshold_faces']:,} triangles: "
            "the neighbouring vertebrae and the contrast vessel's partial-volume rim, not connected to the seed); scipy's 6-connected component of "
            f"the seed has {r['peer_label_voxels']:,} voxels, "
            f"{'exactly the voxels of our grow' if r['same_voxels'] else 'NOT the voxels of our grow'}; "
            f"our mask mesh has {r['mask_faces']:,} triangles, marching cubes' {r['peer_label_faces']:,}.",
        ]
    if "still_eevee" in r:
        lines += ["", f"Still ({args.still_size}²): the mesh in EEVEE ({r['still_eevee']:.0f} s, 4 samples, llvmpipe) "
                  f"beside the MIDA render of the same view ({r['still_mida']:.1f} s): "
                  "`out/bench/segment_eevee.png`, `out/bench/segment_mida.png`; the pair, left MIDA (every voxel of the "
                  "bone range inside the envelope: the neighbouring vertebrae too), right the grown label's mesh "
                  "(the seed's vertebra and the rib stubs the envelope cuts):", "",
                  "![MIDA render and the extracted mesh in EEVEE](images/segment_still.png)"]
    return "\n".join(lines)


if __name__ == "__main__":
    main()
