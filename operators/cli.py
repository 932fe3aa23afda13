"""Command line: `blender --command mida_paint render ...` and `./mida render ...`.

Both run `main(argv)`; it returns a process exit code and prints one line per
problem instead of a traceback.
"""

import argparse
import math
import os
import sys

import bpy
import numpy as np

from ..engine import framing, snapshot, volume_cache
from ..volume import importing, orientation
from ..volume.importers import RawLayout, ReadOptions, ScanImportError, detect
from .import_ops import add_volume_object

FOV_DEG = 30.0


class CliError(Exception):
    pass


def _parser():
    parser = argparse.ArgumentParser(prog="mida_paint", description="MIDA Paint command line")
    sub = parser.add_subparsers(dest="command", required=True)
    render = sub.add_parser("render", help="render a .vdb or a .blend to PNG",
                            description="Render a .vdb (framed by an orbit camera) or a .blend with the MIDA engine.")
    render.add_argument("input", help=".vdb volume or .blend scene")
    render.add_argument("-o", "--output", required=True,
                        help="PNG file; with --frames, '#' characters are replaced by the frame number "
                             "(default: '_####' is appended)")
    render.add_argument("--size", nargs=2, type=int, metavar=("W", "H"), help="image size in pixels")
    render.add_argument("--grid", default=None, help="grid name (default: the first scalar grid)")
    render.add_argument("--range", nargs=2, type=float, metavar=("LO", "HI"),
                        help="visible range in data units (default: from the histogram)")
    render.add_argument("--gamma", type=float, help="-1 DVR, 0 MIDA, 1 MIP")
    render.add_argument("--base-color", nargs=3, type=float, metavar=("R", "G", "B"))
    render.add_argument("--opacity", type=float)
    render.add_argument("--orbit", nargs=2, type=float, metavar=("AZIMUTH", "ELEVATION"),
                        help="place the camera on an orbit framing the volume (degrees)")
    render.add_argument("--frames", nargs=2, type=int, metavar=("START", "END"),
                        help="render this frame range of a .blend (inclusive)")
    render.add_argument("--samples-per-voxel", type=float)
    render.add_argument("--precision", choices=("R16F", "R32F"))
    render.add_argument("--transparent", action="store_true", help="transparent background")
    render.add_argument("--save-blend", help="also save the scene as this .blend")

    imp = sub.add_parser("import", help="import a DICOM/NIfTI/NRRD/MetaImage/TIFF/raw scan into a .vdb",
                         description="Import a scan into a .vdb FloatGrid in physical units (HU for CT) with its "
                                     "true spacing and orientation (patient LPS millimetres).")
    imp.add_argument("input", help="DICOM folder, file or DICOMDIR; .nii/.nii.gz; .nrrd/.nhdr; .mha/.mhd; "
                                   "TIFF file or folder; raw file (with --raw-shape)")
    imp.add_argument("-o", "--output", help="the .vdb to write (default: next to the input)")
    imp.add_argument("--overwrite", action="store_true", help="replace an existing output file")
    imp.add_argument("--list-series", action="store_true", help="list the DICOM series found and exit")
    imp.add_argument("--series", default="", help="DICOM SeriesInstanceUID (default: the one with most slices)")
    imp.add_argument("--time", type=int, default=0, help="time point of a 4D file")
    imp.add_argument("--raw-shape", nargs=3, type=int, metavar=("X", "Y", "Z"), help="raw: dimensions")
    imp.add_argument("--raw-type", default="uint16", help="raw: voxel type (uint8, int16, uint16, float32, ...)")
    imp.add_argument("--raw-big-endian", action="store_true", help="raw: big-endian voxels")
    imp.add_argument("--raw-spacing", nargs=3, type=float, default=(1.0, 1.0, 1.0), metavar=("SX", "SY", "SZ"),
                     help="raw: voxel size in millimetres")
    imp.add_argument("--raw-header", type=int, default=0, help="raw: bytes to skip at the start")
    imp.add_argument("--allow-external-files", action="store_true",
                     help="let a detached header (NRRD, MetaImage, DICOMDIR) reference files outside its folder")
    imp.add_argument("--orientation", default="",
                     help="override the file's axes (see docs/importing.md, 'Orientation override')")
    imp.add_argument("--save-blend", help="also save a .blend with the volume (VDB referenced by a relative path)")
    imp.add_argument("--scale", type=float, default=orientation.DEFAULT_UNITS_PER_MM,
                     help="Blender units per millimetre for --save-blend (default 0.001: metres)")
    imp.add_argument("--scanner-position", action="store_true",
                     help="--save-blend: keep scanner coordinates instead of centring the volume at the origin")
    return parser


def main(argv):
    try:
        args = _parser().parse_args(argv)
    except SystemExit as exc:
        return int(exc.code or 0)
    try:
        if args.command == "render":
            render(args)
        elif args.command == "import":
            import_scan(args)
    except CliError as exc:
        print(f"mida_paint: error: {exc}", file=sys.stderr)
        return 1
    return 0


def new_volume_scene(vdb_path, grid_name=""):
    """Empty scene with a MIDA-rendered volume object reading vdb_path; returns the object."""
    bpy.ops.wm.read_homefile(use_empty=True)
    scene = bpy.context.scene
    scene.render.engine = 'MIDA'
    scene.view_settings.view_transform = 'Standard'
    name = os.path.splitext(os.path.basename(vdb_path))[0] or "Volume"
    volume = bpy.data.volumes.new(name)
    volume.filepath = vdb_path
    volume.mida.grid_name = grid_name or ""
    obj = bpy.data.objects.new(name, volume)
    scene.collection.objects.link(obj)
    bpy.context.view_layer.objects.active = obj
    if scene.world is None:
        scene.world = bpy.data.worlds.new("World")
    scene.world.color = (0.0, 0.0, 0.0)
    return obj


def loaded_volume(obj):
    """The cached dense grid of a volume object, or CliError with the loader's message."""
    entry = volume_cache.get(snapshot.volume_file(obj.data), obj.data.mida.grid_name)
    if entry.error:
        raise CliError(f"{obj.name}: {entry.error}")
    return entry


def place_orbit_camera(obj, azimuth, elevation, name="MIDA Orbit Camera"):
    """Camera on an orbit around the volume's box, framing it; becomes the scene camera."""
    entry = loaded_volume(obj)
    corners = framing.box_corners(np.array(obj.matrix_world) @ entry.grid.index_to_object, entry.grid.shape)
    location, cam_to_world, clip = framing.orbit_camera(corners, azimuth, elevation, FOV_DEG)
    scene = bpy.context.scene
    cam = bpy.data.objects.get(name)
    if cam is None or cam.type != 'CAMERA':
        cam = bpy.data.objects.new(name, bpy.data.cameras.new(name))
        scene.collection.objects.link(cam)
    cam.data.lens_unit = 'FOV'
    cam.data.sensor_fit = 'AUTO'
    cam.data.angle = math.radians(FOV_DEG)
    cam.data.clip_start, cam.data.clip_end = clip
    from mathutils import Matrix
    cam.matrix_world = Matrix(cam_to_world.tolist())
    scene.camera = cam
    return cam


def apply_style_arguments(volume, args):
    for style in (volume.mida.outside, volume.mida.inside):
        if args.range is not None:
            style.range_low, style.range_high = args.range
        if args.gamma is not None:
            style.gamma = args.gamma
        if args.base_color is not None:
            style.base_color = args.base_color
        if args.opacity is not None:
            style.opacity = args.opacity
    if args.range is not None:
        volume.mida.ranges_initialized = True
    if args.samples_per_voxel is not None:
        volume.mida.sample_rate = args.samples_per_voxel
    if args.grid is not None:
        volume.mida.grid_name = args.grid


def render(args):
    path = os.path.abspath(args.input)
    if not os.path.isfile(path):
        raise CliError(f"input not found: {args.input}")
    ext = os.path.splitext(path)[1].lower()
    if ext == ".vdb":
        obj = new_volume_scene(path, args.grid or "")
        volumes = [obj]
    elif ext == ".blend":
        try:
            bpy.ops.wm.open_mainfile(filepath=path, load_ui=False)
        except RuntimeError as exc:
            raise CliError(f"cannot open {args.input}: {exc}") from None
        volumes = [o for o in bpy.context.scene.objects if o.type == 'VOLUME']
    else:
        raise CliError(f"unsupported input {args.input!r}: give a .vdb or a .blend")
    if args.frames and ext != ".blend":
        raise CliError("--frames needs a .blend input")
    scene = bpy.context.scene
    scene.render.engine = 'MIDA'
    for obj in volumes:
        apply_style_arguments(obj.data, args)
        if not obj.data.mida.ranges_initialized:
            from .volume_ops import set_ranges_from_histogram
            error = set_ranges_from_histogram(obj.data)
            if error:
                raise CliError(f"{obj.name}: {error}")
    if args.size:
        scene.render.resolution_x, scene.render.resolution_y = args.size
        scene.render.resolution_percentage = 100
    if args.precision:
        scene.mida.texture_format = args.precision
    if args.transparent:
        scene.render.film_transparent = True
    if args.orbit or (ext == ".vdb"):
        if not volumes:
            raise CliError("--orbit needs a volume in the scene")
        place_orbit_camera(volumes[0], *(args.orbit or (30.0, 15.0)))
    if scene.camera is None:
        raise CliError("the scene has no camera (use --orbit to place one)")
    scene.render.image_settings.file_format = 'PNG'
    scene.render.image_settings.color_mode = 'RGBA' if scene.render.film_transparent else 'RGB'
    output = os.path.abspath(args.output)
    os.makedirs(os.path.dirname(output) or ".", exist_ok=True)
    if args.save_blend:
        bpy.ops.wm.save_as_mainfile(filepath=os.path.abspath(args.save_blend), relative_remap=True)
    if bpy.app.background:
        # Nobody sees a viewport here: keeping the volumes out of the viewport depsgraph
        # stops Blender loading its own copy of every grid (render visibility is unchanged).
        for obj in volumes:
            obj.hide_viewport = True
    if args.frames:
        start, end = args.frames
        if end < start:
            raise CliError("--frames END is before START")
        base, _ = os.path.splitext(output)
        scene.render.filepath = base if "#" in base else base + "_####"
        scene.render.use_file_extension = True
        scene.frame_start, scene.frame_end = start, end
        bpy.ops.render.render(animation=True)
        print(f"mida_paint: rendered frames {start}-{end} to {scene.render.filepath}")
    else:
        scene.render.filepath = output
        scene.render.use_file_extension = False
        bpy.ops.render.render(write_still=True)
        print(f"mida_paint: wrote {output}")


def _print_progress():
    """A progress callback printing every tenth of the way."""
    last = [-1]

    def report(fraction):
        if int(fraction * 10) > last[0]:
            last[0] = int(fraction * 10)
            print(f"mida_paint: {int(fraction * 100)}%", file=sys.stderr, flush=True)
    return report


def import_scan(args):
    source = os.path.abspath(args.input)
    try:
        fmt = detect.detect_format(source)
        if args.list_series:
            if fmt != detect.DICOM:
                raise CliError("--list-series is for DICOM input")
            from ..volume.importers import dicom
            for info in dicom.list_series(source):
                print(f"{info.uid}\t{info.modality}\t{info.slice_count} x {info.rows} x {info.columns}\t"
                      f"{info.description}")
            return
        if args.output:
            if not args.output.lower().endswith(".vdb"):
                raise CliError(f"the output must be a .vdb file: {args.output}")
            folder, name = os.path.split(os.path.abspath(args.output))
            stem = name[:-len(".vdb")]
        else:
            folder, stem = os.path.dirname(os.path.normpath(source)), importing.scan_stem(source)
        out_path = importing.output_path(folder, stem, "OVERWRITE" if args.overwrite else "ERROR")
        os.makedirs(folder, exist_ok=True)
        options = ReadOptions(series_uid=args.series, time_index=args.time, raw=RawLayout(
            tuple(args.raw_shape or (0, 0, 0)), args.raw_type, "big" if args.raw_big_endian else "little",
            tuple(args.raw_spacing), args.raw_header),
            allow_external_files=args.allow_external_files, orientation=args.orientation)
        job = importing.ImportJob(volume_cache.bundled_openvdb(), source, out_path, options, fmt,
                                  on_progress=_print_progress())
        result = job.run()
    except ScanImportError as exc:
        raise CliError(str(exc)) from None
    for warning in result.warnings:
        print(f"mida_paint: warning: {warning}", file=sys.stderr)
    print(f"mida_paint: wrote {result.vdb_path} ({result.modality or 'unknown modality'}, "
          f"{' x '.join(map(str, result.shape))} voxels, {' x '.join(f'{s:.4g}' for s in result.spacing)} mm, "
          f"values {result.value_range[0]:g} to {result.value_range[1]:g} {result.units})")
    if args.save_blend:
        bpy.ops.wm.read_homefile(use_empty=True)
        scene = bpy.context.scene
        scene.render.engine = 'MIDA'
        add_volume_object(bpy.context, result, args.scale, args.scanner_position, source=source)
        blend = os.path.abspath(args.save_blend)
        os.makedirs(os.path.dirname(blend), exist_ok=True)
        bpy.ops.wm.save_as_mainfile(filepath=blend)
        bpy.ops.file.make_paths_relative()
        bpy.ops.wm.save_mainfile()
        print(f"mida_paint: saved {blend}")


_handle = None


def _cli_handler(argv):
    return main(argv)


def register():
    global _handle
    _handle = bpy.utils.register_cli_command("mida_paint", _cli_handler)


def unregister():
    global _handle
    if _handle is not None:
        bpy.utils.unregister_cli_command(_handle)
        _handle = None
