"""Command line: `blender --command mida_paint render ...` and `./mida render ...`.

Both run `main(argv)`; it returns a process exit code (0, or 1 for any failure)
and prints one line per problem instead of a traceback. Every number is checked
by the parser. Outputs are written whole or not at all (volume/safe_write.py):
staged under exclusive temporary names, verified, then given their names; a
failed run removes what it wrote and the folders it created, and no output may
be one of the run's inputs.
"""

import argparse
import contextlib
import math
import os
import re
import signal
import sys
import tempfile
import threading

import bpy
import numpy as np

from ..constants import MAX_CUTTERS
from ..engine import framing, snapshot, status, volume_cache
from ..engine.ranges import set_ranges_from_histogram
from ..volume import importing, orientation, safe_write, vdb
from ..volume.importers import RawLayout, ReadOptions, ScanImportError, detect
from . import view_framing, view_transform
from .import_ops import add_volume_object, apply_scan_look

FOV_DEG = 30.0
MAX_IMAGE_SIDE = 16384          # pixels; larger images exceed GPU texture limits and render black
DEFAULT_ORBIT = (30.0, 15.0)
SCALE_RANGE = (1e-6, 1e6)       # import --scale, Blender units per millimetre
CAP_VALUES = {"grey": 'GREY', "ramp": 'RAMP'}      # --cap: a cutter's cap
# --cut SHAPE NUMBERS: (numbers, the cutter's shape, inverted)
CUT_SHAPES = {"plane": (("NX", "NY", "NZ", "D"), "PLANE", False),
              "box": (("X0", "Y0", "Z0", "X1", "Y1", "Z1"), "BOX", False),
              "crop": (("X0", "Y0", "Z0", "X1", "Y1", "Z1"), "BOX", True)}

# What the output's extension says, as Blender's output settings: (media_type, file_format).
# A multilayer EXR holds every pass the engine registers (update_render_passes), so passes added
# to the engine later reach it without a change here.
OUTPUT_FORMATS = {
    ".png": ('IMAGE', 'PNG'),
    ".jpg": ('IMAGE', 'JPEG'),
    ".jpeg": ('IMAGE', 'JPEG'),
    ".exr": ('IMAGE', 'OPEN_EXR'),
    ".tif": ('IMAGE', 'TIFF'),
    ".tiff": ('IMAGE', 'TIFF'),
    ".mp4": ('VIDEO', 'FFMPEG'),
}
MULTILAYER = ('MULTI_LAYER_IMAGE', 'OPEN_EXR_MULTILAYER')
ALPHA_FORMATS = {'PNG', 'OPEN_EXR', 'OPEN_EXR_MULTILAYER', 'TIFF'}


class CliError(Exception):
    pass


class _Parser(argparse.ArgumentParser):
    """No abbreviations (`--samples` must not mean --samples-per-voxel), and negative numbers
    with exponents read as values: argparse (Python 3.11) takes '-1e38' for an option because
    its negative-number pattern has no exponent; this one also takes -inf and -nan, so that the
    number types refuse them with their own message."""
    NEGATIVE_NUMBER = re.compile(r"^-(?:\d+\.?\d*|\.\d+)(?:e[-+]?\d+)?$|^-(?:inf|infinity|nan)$", re.IGNORECASE)

    def __init__(self, *args, **kwargs):
        kwargs.setdefault("allow_abbrev", False)
        super().__init__(*args, **kwargs)
        self._negative_number_matcher = self.NEGATIVE_NUMBER

    def error(self, message):
        # one line and exit 1 like every other failure (argparse prints usage and exits 2)
        command = self.prog.partition(" ")[2]
        raise CliError(f"{command}: {message}" if command else message)


def _shown(text):
    text = str(text)
    return text if len(text) <= 24 else text[:21] + "..."


def _bound(value):
    """A bound as the user would type it: whole numbers in full (%g shows 1048574 as 1.04857e+06)."""
    return str(int(value)) if float(value).is_integer() and abs(value) < 1e16 else f"{value:g}"


def _number(kind=float, low=-math.inf, high=math.inf, above=False):
    """An argparse type: a finite `kind` in [low, high] (above=True: strictly above low)."""
    def parse(text):
        try:
            value = kind(text)
        except ValueError:
            raise argparse.ArgumentTypeError(
                f"expected {'a whole number' if kind is int else 'a number'}, got {_shown(text)!r}") from None
        if not math.isfinite(value):
            raise argparse.ArgumentTypeError(f"expected a finite number, got {_shown(text)!r}")
        if value < low or value > high or (above and value == low):
            lo, hi = _bound(low), _bound(high)
            bounds = (f"above {lo}" if above else f"at least {lo}") if high == math.inf else \
                f"{'above' if above else 'from'} {lo} {'and at most' if above else 'to'} {hi}"
            raise argparse.ArgumentTypeError(f"must be {bounds}, got {_shown(text)}")
        return value
    parse.__name__ = "int" if kind is int else "number"
    return parse


def _prop_range(owner, name):
    """The hard limits of a registered property, so the parser refuses what Blender would clamp."""
    prop = owner.bl_rna.properties[name]
    return prop.hard_min, prop.hard_max


# The region style options: (option, RegionStyle properties it sets), set in this order (--light is
# checked with the shading --shade chose). Each has an --inside- twin for the inside region (the
# envelope's or the labels'); the plain option addresses the outside region. --preset (a window
# preset, operators/window_presets.py) comes before them all, so that they change what it set.
STYLE_OPTIONS = (("mode", ("mode",)), ("range", ("range_low", "range_high")), ("gamma", ("gamma",)),
                 ("base_color", ("base_color",)), ("opacity", ("opacity",)), ("shade", ("shade",)),
                 ("light", ("light_source",)))
REGION_OPTIONS = ("preset",) + tuple(option for option, _properties in STYLE_OPTIONS)
# Two values of each option's fields in the plain style (reference/style.py): an option matters to a
# style when its mode draws the two differently.
STYLE_PROBES = {"range": ({"low": 0.0, "high": 1.0}, {"low": 0.25, "high": 0.5}),
                "gamma": ({"gamma": -0.5}, {"gamma": 0.5}),
                "base_color": ({"base_color": (1.0, 0.0, 0.0)}, {"base_color": (0.0, 0.0, 1.0)}),
                "opacity": ({"opacity": 0.25}, {"opacity": 0.75}),
                "shade": ({"shade": False}, {"shade": True}),
                "light": ({"light_source": "HEADLIGHT"}, {"light_source": "SCENE"})}
# The command line's words for the properties' values
SHADE_VALUES = {"on": True, "off": False}
LIGHT_VALUES = {"headlight": "HEADLIGHT", "scene": "SCENE"}
OPTION_WORDS = {"shade": SHADE_VALUES, "light": LIGHT_VALUES}


def _add_style_options(render, opacity_max):
    """--mode, --range, --gamma, --base-color, --opacity, --preset, --shade, --light for the outside
    region, and their --inside- twins. A .vdb gets a new scene whose regions start alike: there the plain option
    sets both regions unless its --inside- twin is given."""
    from .. import modes
    for prefix, which, note in (("", "outside region's", " (a .vdb: both regions')"),
                                ("inside-", "inside region's (the envelope's or the labels')", "")):
        render.add_argument(f"--{prefix}mode", choices=modes.NAMES, help=f"the {which} mode{note}")
        render.add_argument(f"--{prefix}range", nargs=2, type=_number(), metavar=("LO", "HI"),
                            help=f"the {which} visible range in data units, LO below HI"
                            + (" (default: from the histogram)" if not prefix else "") + note)
        render.add_argument(f"--{prefix}gamma", type=_number(float, -1.0, 1.0), metavar="GAMMA",
                            help=f"the {which} MIDA gamma: -1 DVR, 0 MIDA, 1 MIP{note}")
        render.add_argument(f"--{prefix}base-color", nargs=3, type=_number(float, 0.0), metavar=("R", "G", "B"),
                            help=f"the {which} colour of the top of the range, each at least 0{note}")
        render.add_argument(f"--{prefix}opacity", type=_number(float, 0.0, opacity_max), metavar="OPACITY",
                            help=f"the {which} opacity, 0 to {opacity_max:g}{note}")
        render.add_argument(f"--{prefix}preset", type=_preset_name, metavar="NAME",
                            help=f"the {which} window preset, as the presets menu lists it (applied first: the "
                                 f"other options change it): {', '.join(_preset_names())}{note}")
        render.add_argument(f"--{prefix}shade", choices=tuple(SHADE_VALUES),
                            help=f"the {which} shading by the gradient, where its mode has a switch{note}")
        render.add_argument(f"--{prefix}light", choices=tuple(LIGHT_VALUES),
                            help=f"what lights the {which} shading: a headlight at the camera or the scene's "
                                 f"lights{note}")


def _preset_names():
    from .window_presets import preset_names
    return preset_names()


def _preset_name(text):
    """An argparse type: a window preset's name, as the presets menu lists it (built-in or the user's)."""
    names = _preset_names()
    if text not in names:
        raise argparse.ArgumentTypeError(f"no window preset named {_shown(text)!r}: use one of {', '.join(names)}")
    return text


def _view_transform_name(text):
    """An argparse type: auto, or a view transform the display device offers (a .blend's own display
    is checked again once it is open)."""
    offered = view_transform.names(bpy.context.scene)
    if text != "auto" and offered and text not in offered:
        raise argparse.ArgumentTypeError(f"expected auto or one of {', '.join(offered)}, got {_shown(text)!r}")
    return text


def _parser():
    from ..props import MIDA_RegionStyle, MIDA_SceneSettings, MIDA_VolumeSettings
    opacity_max = _prop_range(MIDA_RegionStyle, "opacity")[1]
    rate_min, rate_max = _prop_range(MIDA_VolumeSettings, "sample_rate")
    samples_min, samples_max = (int(v) for v in _prop_range(MIDA_SceneSettings, "render_samples"))
    parser = _Parser(prog="mida_paint", description="MIDA Paint command line")
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)
    render = sub.add_parser(
        "render", help="render a .vdb or a .blend to images (PNG, JPEG, EXR, TIFF) or an H.264 MP4",
        description="Render a .vdb (framed by an orbit camera) or a .blend with the MIDA engine. Images "
                    "are rendered to temporary files, checked and then renamed: an existing image of the "
                    "same name is replaced (as Blender does) unless --no-overwrite, an input never is. "
                    "Missing output folders are created, and removed again if the run fails.")
    render.add_argument("input", help=".vdb volume or .blend scene")
    render.add_argument("-o", "--output",
                        help="image or video file; its extension picks the format: .png, .jpg/.jpeg, .exr "
                             "(--multilayer: all passes), .tif/.tiff, .mp4 (H.264). With --frames or -a, '#' "
                             "characters in an image name are replaced by the frame number (default: '_####' "
                             "is appended). Without -o a .blend renders to its own output path and format")
    render.add_argument("-a", "--animation", action="store_true",
                        help="render the .blend's frame range (as blender -b -a)")
    render.add_argument("--video", action="store_true",
                        help="write an H.264 MP4 of the frames (an output without extension gets .mp4)")
    render.add_argument("--multilayer", action="store_true",
                        help="with an .exr output: one multilayer EXR with every render pass")
    render.add_argument("--turntable", type=_number(int, 1, 100000), metavar="FRAMES",
                        help="animate a turntable camera of FRAMES frames around the first volume (mida.flythrough) "
                             "and render those frames")
    side = _number(int, 1, MAX_IMAGE_SIDE)
    render.add_argument("--size", nargs=2, type=side, metavar=("W", "H"),
                        help=f"image size in pixels, 1 to {MAX_IMAGE_SIDE} each")
    render.add_argument("--grid", default=None,
                        help="grid name (default: the first floating-point grid, else the first integer one)")
    _add_style_options(render, opacity_max)
    render.add_argument("--orbit", nargs=2, type=_number(), metavar=("AZIMUTH", "ELEVATION"),
                        help="place the camera on an orbit framing the volume (degrees)")
    render.add_argument("--frames", nargs=2, type=_number(int, -1048574, 1048574), metavar=("START", "END"),
                        help="render this frame range of a .blend (inclusive, END not before START)")
    render.add_argument("--samples-per-voxel", type=_number(float, rate_min, rate_max),
                        help=f"ray samples per voxel edge, {rate_min:g} to {rate_max:g}")
    render.add_argument("--render-samples", type=_number(int, samples_min, samples_max), metavar="N",
                        help=f"frames averaged per pixel, {samples_min} to {samples_max} (jittered rays or a "
                             "path-traced style: refused where every sample would be the same frame)")
    render.add_argument("--cut", nargs="+", action="append", metavar=("SHAPE", "NUMBER"),
                        help="cut the first volume, in its own coordinates (a .vdb's: the file's, millimetres "
                             "for an import; the volume object's local space): 'plane NX NY NZ D' hides where "
                             "NX x + NY y + NZ z < D (the normal points to the side kept), 'box X0 Y0 Z0 X1 Y1 "
                             "Z1' hides that box, 'crop X0 Y0 Z0 X1 Y1 Z1' keeps only it. Repeatable, up to "
                             f"{MAX_CUTTERS} cutters a volume; each is an Empty parented to the volume "
                             "(mida.cutter_add)")
    render.add_argument("--cap", choices=tuple(CAP_VALUES),
                        help="draw the --cut faces with the data: greyscale over the visible range, or the "
                             "region style's colour ramp")
    render.add_argument("--slices", nargs="*", type=_number(), metavar="X Y Z",
                        help="add the axial, coronal and sagittal slices (mida.add_orthogonal_slices) through "
                             "the point X Y Z of the first volume, in its own coordinates as --cut (no numbers: "
                             "its centre), with the window from its histogram")
    render.add_argument("--labels", metavar="FILE",
                        help="show the labels of a label map on the first volume as its inside region, drawn "
                             "each in its own colour (the inside mode, unless --inside-mode or --inside-preset "
                             "is given): a map .vdb (`import SEG --labels-for SCAN.vdb`) or a segmentation "
                             "(NIfTI, NRRD, .seg.nrrd, MetaImage) on the volume's voxels, imported as that does "
                             "for this run only")
    render.add_argument("--precision", choices=("R16F", "R32F"))
    render.add_argument("--transparent", action="store_true", help="transparent background")
    render.add_argument("--view-transform", type=_view_transform_name, metavar="TRANSFORM",
                        help="Blender's view transform: auto (AgX where a style is lit by the scene's lights or "
                             "path-traced, so that highlights roll off; Standard otherwise, so that unlit colours "
                             "are exact), or one of " + ", ".join(view_transform.names(bpy.context.scene))
                             + ". Default: auto for a .vdb; a .blend keeps its own")
    exposure_min, exposure_max = _prop_range(bpy.types.ColorManagedViewSettings, "exposure")
    render.add_argument("--exposure", type=_number(float, exposure_min, exposure_max), metavar="EV",
                        help=f"Blender's exposure in stops, {exposure_min:g} to {exposure_max:g} (default: the "
                             "scene's, 0 for a .vdb)")
    render.add_argument("--save-blend", help="also save the scene as this .blend")
    render.add_argument("--no-overwrite", action="store_true",
                        help="fail instead of replacing an existing image or .blend")

    imp = sub.add_parser("import", help="import a DICOM/NIfTI/NRRD/MetaImage/TIFF/raw scan into a .vdb",
                         description="Import a scan into a .vdb FloatGrid in physical units (HU for CT) with its "
                                     "true spacing and orientation (patient LPS millimetres). The .vdb is "
                                     "written to a temporary file, read back and only then renamed; an "
                                     "existing file is never replaced without --overwrite.")
    imp.add_argument("input", help="DICOM folder, file or DICOMDIR; .nii/.nii.gz; .nrrd/.nhdr; .mha/.mhd; "
                                   "TIFF file or folder; raw file (with --raw-shape)")
    imp.add_argument("-o", "--output", help="the .vdb to write (default: next to the input)")
    imp.add_argument("--overwrite", action="store_true",
                     help="replace an existing output file (never the scan itself)")
    imp.add_argument("--list-series", action="store_true",
                     help="list the DICOM series found and exit")
    imp.add_argument("--series", default="", help="DICOM SeriesInstanceUID (default: the one with most slices)")
    imp.add_argument("--time", type=_number(int, 0), default=0, help="time point of a 4D file (from 0)")
    imp.add_argument("--raw-shape", nargs=3, type=_number(int, 1), metavar=("X", "Y", "Z"),
                     help="raw: dimensions, each at least 1")
    imp.add_argument("--raw-type", default="uint16", help="raw: voxel type (uint8, int16, uint16, float32, ...)")
    imp.add_argument("--raw-big-endian", action="store_true", help="raw: big-endian voxels")
    imp.add_argument("--raw-spacing", nargs=3, type=_number(float, 0.0, above=True), default=(1.0, 1.0, 1.0),
                     metavar=("SX", "SY", "SZ"), help="raw: voxel size in millimetres, each above 0")
    imp.add_argument("--raw-header", type=_number(int, 0), default=0, help="raw: bytes to skip at the start")
    imp.add_argument("--allow-external-files", action="store_true",
                     help="let a detached header (NRRD, MetaImage, DICOMDIR) reference files outside its folder")
    imp.add_argument("--orientation", default="",
                     help="override the file's axes (see docs/importing.md, 'Orientation override')")
    imp.add_argument("--save-blend", help="also save a .blend with the volume (VDB referenced by a relative "
                                          "path) and the camera `render` would place")
    # below the import dialog's minimum or far above a millimetre a unit, Blender's 32-bit positions
    # (and the camera's clipping) cannot hold the volume: 1e300 saved a .blend with a NaN camera
    imp.add_argument("--scale", type=_number(float, *SCALE_RANGE), default=orientation.DEFAULT_UNITS_PER_MM,
                     help=f"Blender units per millimetre for --save-blend, {SCALE_RANGE[0]:g} to "
                          f"{SCALE_RANGE[1]:g} (default 0.001: metres)")
    imp.add_argument("--scanner-position", action="store_true",
                     help="--save-blend: keep scanner coordinates instead of centring the volume at the origin")
    imp.add_argument("--labels-for", metavar="SCAN.vdb",
                     help="import INPUT as a label map (segmentation: NIfTI, NRRD, .seg.nrrd, MetaImage) on the "
                          "voxels of this imported scan; -o defaults to SCAN_labelmap_NAME.vdb beside it")
    imp.add_argument("--color-table", metavar="FILE",
                     help="--labels-for: name and colour the labels from this table (Slicer .ctbl/.txt, ITK-SNAP "
                          "label description, FreeSurfer LUT) instead of the file's own or one beside it")
    return parser


def _check_pairs(args):
    """What the per-number types cannot see: a range's order, a frame range's."""
    if args.command != "render":
        return
    for option in ("range", "inside_range"):
        pair = getattr(args, option)
        if pair is not None and not pair[0] < pair[1]:
            raise CliError(f"render: argument {_flag(option)}: LO must be below HI, got {pair[0]:g} {pair[1]:g}")
    if args.frames is not None and args.frames[1] < args.frames[0]:
        raise CliError(f"render: argument --frames: END is before START, got {args.frames[0]} {args.frames[1]}")
    if args.frames is not None and (args.animation or args.turntable):
        raise CliError("render: --frames, -a and --turntable each choose the frames; give one of them")
    args.cuts = [_parse_cut(words) for words in args.cut or ()]
    if len(args.cuts) > MAX_CUTTERS:
        raise CliError(f"render: argument --cut: at most {MAX_CUTTERS} cutters a volume, got {len(args.cuts)}")
    if args.cap and not args.cuts:
        raise CliError("render: --cap draws the faces of --cut; give --cut too")
    if args.slices is not None and len(args.slices) not in (0, 3):
        raise CliError(f"render: argument --slices: expected no numbers (the volume's centre) or X Y Z, "
                       f"got {len(args.slices)}")


def _parse_cut(words):
    """(shape, invert, numbers) of one --cut SHAPE NUMBERS; CliError (one line) where they do not make one."""
    kind, numbers = words[0], words[1:]
    if kind not in CUT_SHAPES:
        raise CliError(f"render: argument --cut: unknown shape {_shown(kind)!r}: use one of {', '.join(CUT_SHAPES)}")
    names, shape, invert = CUT_SHAPES[kind]
    if len(numbers) != len(names):
        raise CliError(f"render: argument --cut: {kind} takes {len(names)} numbers ({' '.join(names)}), "
                       f"got {len(numbers)}")
    try:
        values = [_number()(text) for text in numbers]
    except argparse.ArgumentTypeError as exc:
        raise CliError(f"render: argument --cut: {exc}") from None
    if shape == "PLANE":
        if not np.any(values[:3]) or not np.isfinite(np.linalg.norm(values[:3])):
            raise CliError(f"render: argument --cut: plane's normal {' '.join(numbers[:3])} has no direction")
    else:
        for axis, lo, hi in zip("XYZ", values[:3], values[3:]):
            if not lo < hi:
                raise CliError(f"render: argument --cut: {kind}'s {axis}0 must be below {axis}1, got {lo:g} {hi:g}")
    return shape, invert, np.array(values, np.float64)


def _warn(text):
    print(f"mida_paint: warning: {text}", file=sys.stderr)


def _one_line(exc):
    text = " ".join(str(exc).split())
    return text if len(text) <= 300 else text[:297] + "..."


def main(argv):
    with _signals_as_interrupt():
        return _main(argv)


@contextlib.contextmanager
def _signals_as_interrupt():
    """SIGTERM and SIGHUP end a run as Ctrl-C does (KeyboardInterrupt): what the run wrote is
    removed, folders and temporary files included (their default kills the process on the spot).
    Python runs the handler between bytecodes, so a long library call (a VDB write) finishes first."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def interrupt(_signum, _frame):
        raise KeyboardInterrupt
    previous = {signum: signal.signal(signum, interrupt) for signum in (signal.SIGTERM, signal.SIGHUP)}
    try:
        yield
    finally:
        for signum, handler in previous.items():
            signal.signal(signum, signal.SIG_DFL if handler is None else handler)


def _main(argv):
    try:
        args = _parser().parse_args(argv)
        _check_pairs(args)
        if args.command == "render":
            render(args)
        elif args.command == "import":
            import_scan(args)
    except SystemExit as exc:       # --help
        return 0 if exc.code in (0, None) else 1
    except (CliError, ScanImportError, safe_write.WriteError) as exc:
        print(f"mida_paint: error: {_one_line(exc)}", file=sys.stderr)
        return 1
    except MemoryError:
        print("mida_paint: error: not enough memory", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print("mida_paint: interrupted; nothing was written", file=sys.stderr)
        return 1
    except Exception as exc:        # last resort: a bug, still one line and no traceback
        print(f"mida_paint: error: {type(exc).__name__}: {_one_line(exc)}", file=sys.stderr)
        return 1
    return 0


def new_volume_scene(vdb_path, grid_name=""):
    """Empty scene with a MIDA-rendered volume object reading vdb_path; returns the object."""
    bpy.ops.wm.read_homefile(use_empty=True)
    scene = bpy.context.scene
    scene.render.engine = 'MIDA'
    name = os.path.splitext(os.path.basename(vdb_path))[0] or "Volume"
    volume = bpy.data.volumes.new(name)
    volume.filepath = vdb_path
    volume.mida.grid_name = grid_name or ""
    # a .vdb an import wrote keeps the scan's modality: it gets the look the import's .blend gets
    apply_scan_look(volume.mida, *vdb.scan_metadata(volume_cache.bundled_openvdb(), vdb_path, grid_name or ""))
    obj = bpy.data.objects.new(name, volume)
    scene.collection.objects.link(obj)
    view_transform.set_by_styles(scene)       # Standard for the unlit and headlit looks of an import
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


def place_orbit_camera(obj, azimuth, elevation, name="MIDA Orbit Camera", box=None, intervals=None, entry=None):
    """Camera on an orbit around the volume, framing what its styles show (its visible macro cells:
    view_framing.volume_content; the whole box where nothing is visible); becomes the scene camera.
    box: (index_to_object, shape) of voxels to frame whole, without loading the file; intervals: the
    visible intervals to frame (default: its styles'); entry: the loaded volume, when the caller has
    it. The camera records its placement, so a render at another aspect places it again."""
    if box is None:
        entry = entry or loaded_volume(obj)
        points, corners, intervals = view_framing.volume_content(obj, entry, intervals)
    else:
        points = corners = framing.box_corners(np.array(obj.matrix_world) @ box[0], box[1])
        intervals = None
    scene = bpy.context.scene
    aspect = view_framing.frame_aspect(scene)
    location, cam_to_world, clip = framing.orbit_camera(points, azimuth, elevation, FOV_DEG, aspect=aspect,
                                                        clip_corners=corners)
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
    view_framing.record_placement(cam, obj, azimuth, elevation, intervals, aspect)
    return cam


def reframe_placed_camera(scene):
    """Place the scene camera again for the frame's aspect when place_orbit_camera placed it for another
    (a .blend rendered at another --size) and nobody has moved it since: the same orbit and visible
    intervals. A user's own camera, or one moved, keyframed or given another lens, stays. True if moved."""
    record = view_framing.placement(scene.camera)
    if record is None or math.isclose(record["aspect"], view_framing.frame_aspect(scene), rel_tol=1e-6):
        return False
    obj = record["object"]
    entry = loaded_volume(obj)
    box = (entry.grid.index_to_object, entry.grid.shape) if record["whole_box"] else None
    place_orbit_camera(obj, record["azimuth"], record["elevation"], scene.camera.name, box, record["intervals"], entry)
    return True


def _flag(option):
    return "--" + option.replace("_", "-")


def _region_flag(region, option):
    """The command line option that sets `option` of a region: --OPTION (outside), --inside-OPTION."""
    return _flag(option if region == "outside" else "inside_" + option)


def style_changes(args, fresh, labels_mode=None):
    """{'outside': {option: value}, 'inside': {...}}: what the style options ask of each region.
    fresh (a .vdb's new scene, whose regions start alike): a plain option sets both regions
    unless its --inside- twin is given; on a .blend it sets the outside region only, so a
    painted window keeps its inside style. labels_mode (--labels: the mode that draws labels in
    their colours): the inside region's mode unless --inside-mode or --inside-preset chooses one;
    the labels' region then has a style of its own, which the plain options leave alone."""
    changes = {"outside": {}, "inside": {}}
    if labels_mode and args.inside_mode is None and args.inside_preset is None:
        changes["inside"]["mode"] = labels_mode
        fresh = False
    for option in REGION_OPTIONS:
        outside, inside = getattr(args, option), getattr(args, "inside_" + option)
        if outside is not None:
            changes["outside"][option] = outside
        if inside is not None:
            changes["inside"][option] = inside
        elif fresh and outside is not None:
            changes["inside"][option] = outside
    return changes


def _drawn(style):
    """What a plain style (reference/style.py) sends to the shader, as its mode and its shading
    capability pack it."""
    from .. import modes
    mode = modes.of_style(style)
    parts = [{k: np.asarray(v).tolist() for k, v in modes.pack_region("outside", style, (0.0, 1.0)).items()}]
    for table in (mode.lut, mode.lut2d):
        parts.append(None if table is None else np.asarray(table(style)).tobytes())
    parts.append(modes.features([style]))
    return parts


def uses_option(style, option):
    """True when the option changes what this region draws: its mode (the registry's pack, ramp,
    2D TF and shading capability) draws two values of the option differently, as the style is set
    up otherwise (a DVR style draws its colour ramp, not its base colour; MIDA reads gamma, DVR does
    not; the isosurface is always shaded)."""
    import dataclasses
    plain = style.to_style()
    first, second = (dataclasses.replace(plain, **probe) for probe in STYLE_PROBES[option])
    return _drawn(first) != _drawn(second)


def _option_value(option, value):
    """A style option's value as its property holds it."""
    words = OPTION_WORDS.get(option)
    return words[value] if words else value


def apply_style_arguments(obj, changes):
    """Set the regions' style options: the preset first, then the others in STYLE_OPTIONS' order;
    CliError for an option that would change nothing in its region, so no option is silently ignored."""
    from .. import modes
    from .window_presets import apply_window_preset
    settings = obj.data.mida
    for region, options in changes.items():
        style = getattr(settings, region)
        if "preset" in options and not apply_window_preset(style, options["preset"]):
            raise CliError(f"{_region_flag(region, 'preset')}: no window preset named {options['preset']!r}")
        if "mode" in options:
            style.mode = options["mode"]
        for option, properties in STYLE_OPTIONS[1:]:
            if option not in options:
                continue
            mode = modes.of_style(style)
            if not uses_option(style, option):
                readers = ", ".join(m.label for m in modes.MODES.values() if set(properties) <= set(m.properties))
                raise CliError(f"{_region_flag(region, option)} changes nothing: the {region} region of {obj.name} "
                               f"renders in {mode.label} mode, which does not use it as the region "
                               f"is set up (modes that can: {readers}; {_region_flag(region, 'mode')} sets the mode)")
            if option == "light" and not mode.shading.shaded(style):
                raise CliError(f"{_region_flag(region, option)} changes nothing: the {region} region of {obj.name} "
                               f"is not shaded ({_region_flag(region, 'shade')} on shades it)")
            value = _option_value(option, options[option])
            if option == "light" and value == 'SCENE' and not any(
                    o.type == 'LIGHT' and not o.hide_render for o in bpy.context.scene.objects):
                raise CliError(f"{_region_flag(region, option)} scene changes nothing: the scene has no lights, "
                               "and the headlight lights a style there")
            if option == "range":
                style.range_low, style.range_high = value
                settings.ranges_initialized = True
            else:
                setattr(style, properties[0], value)


def _identity(path):
    """(device, inode) of an existing file, through links; None otherwise."""
    try:
        st = os.stat(path)
    except (OSError, ValueError):
        return None
    return st.st_dev, st.st_ino


class Outputs:
    """The files and folders one run writes: staged (verified temporary files), then published
    together; on failure everything this run made is removed (rollback)."""

    def __init__(self, inputs):
        self.inputs = [os.path.abspath(p) for p in inputs]
        self._input_files = {_identity(p) for p in self.inputs} - {None}     # a sequence may have thousands
        self._input_folders = [p for p in self.inputs if os.path.isdir(p)]
        self.folders = []           # created by this run
        self.staged = []            # (tmp, final, if_exists)
        self.published = []         # final names this run created or replaced

    def check(self, path, what, if_exists="OVERWRITE"):
        """Refuse, before any work, an output that is an input, a folder, or (if_exists 'ERROR')
        an existing file; make its folder."""
        if if_exists == "ERROR" and os.path.lexists(path):
            raise CliError(f"{path} exists; choose another name or allow overwriting")
        self.refuse_input(path, what)
        if os.path.isdir(path):
            raise CliError(f"the {what} {path} is a folder")
        folder = os.path.dirname(path)
        self.folders += safe_write.ensure_folder(folder)
        safe_write.check_writable(folder)

    def refuse_input(self, path, what):
        if _identity(path) in self._input_files or (os.path.lexists(path) and any(
                safe_write.inside(path, folder) for folder in self._input_folders)):
            raise CliError(f"the {what} {path} is an input of this run; choose another name")

    def stage(self, final, write, verify, if_exists, by_name=False):
        self.staged.append((safe_write.stage(final, write, verify, by_name), final, if_exists))

    def publish(self):
        while self.staged:
            tmp, final, if_exists = self.staged[0]
            self.published.append(safe_write.publish(tmp, final, if_exists))
            self.staged.pop(0)

    def rollback(self):
        for tmp, _final, _mode in self.staged:
            safe_write.discard(tmp)
        for path in self.published:
            safe_write.discard(path)
        safe_write.remove_folders(self.folders)
        self.staged, self.published, self.folders = [], [], []


def _render_size(render_settings):
    scale = render_settings.resolution_percentage / 100.0
    return (max(1, int(render_settings.resolution_x * scale)), max(1, int(render_settings.resolution_y * scale)))


def _png_check(expected):
    """A verifier: the PNG is complete and has the expected size (None: any size)."""
    def verify(path):
        _check_size(safe_write.png_size(path), expected)
    return verify


def _check_size(size, expected, what="image"):
    if expected is not None and tuple(size) != tuple(expected):
        raise safe_write.WriteError(f"the rendered {what} is {size[0]} x {size[1]}, expected "
                                    f"{expected[0]} x {expected[1]}")


def _image_check(expected, file_format):
    """A verifier for any image format: every part (a multilayer EXR has one per pass) reads back
    whole through OpenImageIO, Blender's own image library, at the expected size."""
    if file_format == 'PNG':
        return _png_check(expected)

    def verify(path):
        bpy.utils.expose_bundled_modules()
        import OpenImageIO as oiio
        with _native_stderr_muted():    # OpenEXR prints a line a damaged chunk; geterror() has the gist
            image = oiio.ImageInput.open(path)
            if image is None:
                raise safe_write.WriteError(f"the written {file_format} file does not open: "
                                            f"{_one_line(oiio.geterror())}")
            try:
                part = 0
                while image.seek_subimage(part, 0):
                    spec = image.spec()
                    _check_size((spec.width, spec.height), expected)
                    if image.read_image(part, 0, 0, spec.nchannels, 'float') is None:
                        raise safe_write.WriteError(f"the written {file_format} file is incomplete: "
                                                    f"{_one_line(image.geterror())}")
                    part += 1
                if part == 0:
                    raise safe_write.WriteError(f"the written {file_format} file holds no image")
            finally:
                image.close()
    return verify


@contextlib.contextmanager
def _native_stderr_muted():
    """fd 2 on /dev/null for a short library call that reports its errors to us anyway."""
    sys.stderr.flush()
    saved = os.dup(2)
    try:
        with open(os.devnull, "wb") as null:
            os.dup2(null.fileno(), 2)
        yield
    finally:
        os.dup2(saved, 2)
        os.close(saved)


def _video_check(expected, frame_count):
    """A verifier: Blender opens the movie and counts the frames it should hold, at the size."""
    def verify(path):
        clip = bpy.data.movieclips.load(path, check_existing=False)
        try:
            duration, size = clip.frame_duration, tuple(clip.size)
        finally:
            bpy.data.movieclips.remove(clip)
        if duration != frame_count:
            raise safe_write.WriteError(f"the written video holds {duration} frames, expected {frame_count}")
        _check_size(size, expected, "video")
    return verify


def _blend_check(scene):
    """A verifier: the saved .blend reads back with the scene's objects."""
    wanted = {o.name for o in scene.objects}

    def verify(path):
        with bpy.data.libraries.load(path) as (saved, _):
            missing = wanted - set(saved.objects)
        if missing:
            raise safe_write.WriteError(f"the saved .blend lacks {len(missing)} of its objects")
    return verify


def _blend_path(argument):
    if not argument:
        return None
    if os.path.splitext(argument)[1].lower() != ".blend":
        raise CliError(f"--save-blend must name a .blend file: {argument}")
    return os.path.abspath(argument)


def save_blend(outputs, path, scene, if_exists, relative_remap=True):
    """Stage a copy of the open file at path; relative_remap: make relative paths relative to
    its folder (the temporary file is in that folder)."""
    prefs = bpy.context.preferences.filepaths
    versions = prefs.save_version

    def write(tmp):
        prefs.save_version = 0      # no .blend1 backup of our empty temporary file
        try:
            bpy.ops.wm.save_as_mainfile(filepath=tmp, copy=True, relative_remap=relative_remap)
        except RuntimeError as exc:
            raise CliError(f"cannot save {path}: {_one_line(exc)}") from None
        finally:
            prefs.save_version = versions
    outputs.stage(path, write, _blend_check(scene), if_exists, by_name=True)


def _check_volumes(volumes):
    """Every volume that renders must load: a missing or unreadable file is an error, not a black image."""
    for obj in volumes:
        if not obj.hide_render:
            loaded_volume(obj)


def check_drawable(obj, texture_format):
    """CliError (one line, why, and the option that helps) for a volume the renderer would draw as a
    black image (engine/drawable.py)."""
    from ..engine import drawable
    grid = loaded_volume(obj).grid
    styles = [getattr(obj.data.mida, region).to_style() for region in ("outside", "inside")]
    found = drawable.problem(grid, styles, texture_format, np.array(obj.matrix_world) @ grid.index_to_object)
    if found is None:
        return
    kind, fact, value = found
    remedy = {drawable.HALF_FLOAT: "use --precision R32F", drawable.BEYOND_FLOAT32: "rescale the data",
              drawable.ONE_VALUE: f"give --range LO HI with LO below {value:g} and HI at least {value:g}",
              drawable.TOO_FAR: "move it nearer the origin"}[kind]
    raise CliError(f"{obj.name}: {fact}; {remedy}")


def _expected_size(scene):
    return None if scene.render.use_border and scene.render.use_crop_to_border else _render_size(scene.render)


def _frame_errors(scene):
    return [f"{o.name}: {status.error_for(o.name)}" for o in scene.objects if status.error_for(o.name)]


def _render_to(outputs, scene, final, if_exists):
    """Render the current frame to a temporary file in the scene's image format, check it and
    stage it for final."""
    def write(target):
        scene.render.filepath = target
        scene.render.use_file_extension = False
        status.begin_frame()
        try:
            bpy.ops.render.render(write_still=True)
        except RuntimeError as exc:
            raise _write_failure(exc, final) from None
        errors = _frame_errors(scene)
        if errors:
            raise CliError(f"frame {scene.frame_current}: {errors[0]}")
    outputs.stage(final, write, _image_check(_expected_size(scene), scene.render.image_settings.file_format),
                  if_exists)


def _write_failure(exc, final):
    """The error for a render whose image could not be written, naming the file the user asked for:
    Blender names the temporary file (/proc/self/fd/N) and blames errno, which a full disk leaves
    at 'Operation not permitted' (JPEG) or 'Success' (TIFF)."""
    if safe_write.disk_full(os.path.dirname(final)):
        return safe_write.WriteError(f"cannot write {final}: no space left on device")
    return CliError(f"render failed: {re.sub(r'/proc/self/fd/[0-9]+', final, _one_line(exc))}")


def _render_video(outputs, scene, frames, final, if_exists):
    """Render frames (start, end) as one movie through Blender's FFmpeg output, check it, stage it."""
    start, end = frames
    errors = []

    def collect(scene_rendered, *_):
        errors.extend(f"frame {scene_rendered.frame_current}: {e}" for e in _frame_errors(scene_rendered))
        _frame_progress(scene_rendered.frame_current, frames)

    def write(target):
        scene.render.filepath = target
        scene.render.use_file_extension = False
        scene.frame_start, scene.frame_end = start, end
        status.begin_frame()
        bpy.app.handlers.render_post.append(collect)
        try:
            bpy.ops.render.render(animation=True)
        except RuntimeError as exc:
            raise CliError(f"render failed: {_one_line(exc)}") from None
        finally:
            bpy.app.handlers.render_post.remove(collect)
        if errors:
            raise CliError(errors[0])
    outputs.stage(final, write, _video_check(_expected_size(scene), end - start + 1), if_exists, by_name=True)


def write_video(scene, frames, path, if_exists="OVERWRITE"):
    """Render frames (start, end) of scene into the H.264 MP4 at path, staged and verified as the
    CLI's outputs are (for scripts such as examples/demo.py); CliError/WriteError on failure, and
    then nothing is left behind."""
    set_output_format(scene, 'VIDEO', 'FFMPEG')
    _apply_color_mode(scene)
    width, height = _render_size(scene.render)
    if width % 2 or height % 2:
        raise CliError(f"H.264 needs an even width and height, got {width} x {height}")
    outputs = Outputs([])
    try:
        outputs.check(path, "video", if_exists)
        _render_video(outputs, scene, frames, path, if_exists)
        outputs.publish()
    except BaseException:
        outputs.rollback()
        raise


def _frame_progress(frame, frames):
    """One stderr line a finished frame of a range, for farm logs and long runs."""
    start, end = frames
    print(f"mida_paint: frame {frame} done ({frame - start + 1}/{end - start + 1})", file=sys.stderr, flush=True)


def output_format(path, video=False, multilayer=False):
    """(media_type, file_format, path) for an output name; CliError (one line) for an unknown extension."""
    ext = os.path.splitext(path)[1].lower()
    if video:
        if ext == "":
            path, ext = path + ".mp4", ".mp4"
        elif ext != ".mp4":
            raise CliError(f"--video writes an .mp4 file, not {ext}: {path}")
    if ext not in OUTPUT_FORMATS:
        known = ", ".join(sorted(OUTPUT_FORMATS))
        raise CliError(f"unknown output extension {ext or '(none)'!r} in {path}: use one of {known}")
    if multilayer:
        if ext != ".exr":
            raise CliError(f"--multilayer needs an .exr output, not {path}")
        return (*MULTILAYER, path)
    return (*OUTPUT_FORMATS[ext], path)


def set_output_format(scene, media_type, file_format):
    """Switch the scene's output to this format; the scene's own settings (depth, quality, codec)
    stay when it already writes this format. Video: H.264 in MP4."""
    settings = scene.render.image_settings
    if (settings.media_type, settings.file_format) != (media_type, file_format):
        settings.media_type = media_type
        settings.file_format = file_format
    if file_format == 'FFMPEG':
        ffmpeg = scene.render.ffmpeg
        ffmpeg.format, ffmpeg.codec, ffmpeg.audio_codec = 'MPEG4', 'H264', 'NONE'


def _apply_color_mode(scene):
    settings = scene.render.image_settings
    alpha = scene.render.film_transparent and settings.file_format in ALPHA_FORMATS
    settings.color_mode = 'RGBA' if alpha else 'RGB'


_LAST_DIGITS = re.compile(r"(\d+)(?!.*\d)")     # the frame number of a sequence's file, as Blender finds it


def sequence_files(path):
    """path and every file of its numbered family in its folder (head_0001.vdb, head_0002.vdb, ...:
    the name with any number in place of its last digits), as a volume sequence may read them."""
    folder, name = os.path.split(path)
    match = _LAST_DIGITS.search(name)
    if match is None:
        return [path]
    family = re.compile(re.escape(name[:match.start()]) + r"\d+" + re.escape(name[match.end():]))
    try:
        names = sorted(os.listdir(folder or "."))
    except OSError:
        return [path]
    return [path] + [os.path.join(folder, n) for n in names if family.fullmatch(n) and n != name]


def volume_inputs(volume):
    """Every file a render of this Volume may read: its file, a sequence's whole family (each frame
    reads its own), and its labels' masks."""
    return _volume_files(volume) + [bpy.path.abspath(label.filepath, library=volume.library)
                                    for label in volume.mida.labels if label.filepath]


def _volume_files(volume):
    """The Volume's file, or a sequence's whole family (each frame reads its own)."""
    path = bpy.path.abspath(volume.filepath, library=volume.library)
    return sequence_files(path) if volume.is_sequence else [path]


def refuse_special_volume_files(blend):
    """CliError for a .blend whose volume file (a sequence: any file of it) is a fifo, a device or
    a folder: Blender opens its volume files while it reads the .blend (open_mainfile), and a fifo
    blocks it for good. The volumes are linked to look at their paths, which reads no volume file."""
    if bpy.data.filepath and safe_write.same_file(bpy.data.filepath, blend):
        # the open file (a script's): Blender cannot link from it, and its volumes are loaded already
        _refuse_special_files(v for v in bpy.data.volumes if v.library is None)
        return
    try:
        with bpy.data.libraries.load(blend, link=True) as (source, linked):
            linked.volumes = list(source.volumes)
    except (OSError, RuntimeError, ValueError) as exc:
        raise CliError(f"cannot open {blend}: {_one_line(exc)}") from None
    library = None
    try:
        library = next((v.library for v in linked.volumes if v is not None), None)
        _refuse_special_files(v for v in linked.volumes if v is not None)
    finally:
        for volume in linked.volumes:
            if volume is not None:
                bpy.data.volumes.remove(volume)
        if library is not None:
            bpy.data.libraries.remove(library)


def _refuse_special_files(volumes):
    for volume in volumes:
        for candidate in _volume_files(volume):
            if os.path.exists(candidate) and not os.path.isfile(candidate):
                raise CliError(f"{volume.name}: its volume file {candidate} is not a regular file")


def render(args):
    path = os.path.abspath(args.input)
    if os.path.exists(path) and not os.path.isfile(path):
        raise CliError(f"the input {args.input} is not a regular file")
    if not os.path.isfile(path):
        raise CliError(f"input not found: {args.input}")
    ext = os.path.splitext(path)[1].lower()
    if ext not in (".vdb", ".blend"):
        raise CliError(f"unsupported input {args.input!r}: give a .vdb or a .blend")
    if (args.frames or args.animation) and ext != ".blend":
        raise CliError("--frames and -a need a .blend input (a .vdb: --turntable FRAMES)")
    if ext == ".vdb":
        obj = new_volume_scene(path, args.grid or "")
        volumes = [obj]
    else:
        refuse_special_volume_files(path)
        try:
            bpy.ops.wm.open_mainfile(filepath=path, load_ui=False)
        except RuntimeError as exc:
            raise CliError(f"cannot open {args.input}: {_one_line(exc)}") from None
        volumes = [o for o in bpy.context.scene.objects if o.type == 'VOLUME']
    scene = bpy.context.scene
    labels = [os.path.abspath(args.labels)] if args.labels else []
    outputs = Outputs([path] + labels + [f for o in volumes for f in volume_inputs(o.data)])
    with contextlib.ExitStack() as stack:
        # a segmentation given to --labels is imported into a folder of this run's, removed after it
        folder = stack.enter_context(tempfile.TemporaryDirectory(prefix="mida_labels_")) \
            if labels and not labels[0].lower().endswith(".vdb") else None
        try:
            _render(args, scene, volumes, ext, outputs, folder)
        except BaseException:
            outputs.rollback()
            raise


def _plan_output(args, scene, ext, outputs):
    """(is_video, frame range or None, output path or None): what the arguments and, for a .blend
    without -o, the scene's output settings ask for. Sets the scene's output format."""
    if args.output:
        outputs.refuse_input(os.path.abspath(args.output), "output")
        if os.path.isdir(args.output):
            raise CliError(f"the output {os.path.abspath(args.output)} is a folder")
        media_type, file_format, output = output_format(os.path.abspath(args.output), args.video, args.multilayer)
        set_output_format(scene, media_type, file_format)
    elif ext == ".blend":
        if args.video:
            set_output_format(scene, 'VIDEO', 'FFMPEG')
        elif args.multilayer:
            set_output_format(scene, *MULTILAYER)
        output = None      # the scene's own output path (Blender's Output Properties)
    else:
        raise CliError("a .vdb needs -o OUTPUT")
    settings = scene.render.image_settings
    is_video = settings.media_type == 'VIDEO'
    if is_video and settings.file_format != 'FFMPEG':
        raise CliError("the scene's video output is not FFmpeg; use -o NAME.mp4")
    if args.frames:
        frames = tuple(args.frames)
    elif args.turntable:
        frames = (1, args.turntable)
    elif args.animation or is_video:
        if ext != ".blend":
            raise CliError("a .vdb has no animation: use --turntable FRAMES")
        frames = (scene.frame_start, scene.frame_end)
    else:
        frames = None
    return is_video, frames, output


def _image_finals(scene, output, frames):
    """(frame, final path) of each image to write."""
    if output is None:      # the scene's output path, numbered as Blender numbers it
        scene.render.filepath = bpy.path.abspath(scene.render.filepath or "//")
        if frames is None:
            return [(scene.frame_current, scene.render.frame_path(frame=scene.frame_current))]
        return [(f, scene.render.frame_path(frame=f)) for f in range(frames[0], frames[1] + 1)]
    if frames is None:
        return [(scene.frame_current, output)]
    base, file_ext = os.path.splitext(output)
    scene.render.filepath = (base if "#" in base else base + "_####") + file_ext
    scene.render.use_file_extension = False
    return [(f, scene.render.frame_path(frame=f)) for f in range(frames[0], frames[1] + 1)]


def _render(args, scene, volumes, ext, outputs, labels_folder=None):
    if_exists = "ERROR" if args.no_overwrite else "OVERWRITE"
    scene.render.engine = 'MIDA'
    is_video, frames, output = _plan_output(args, scene, ext, outputs)
    if is_video:
        if output is None:
            scene.render.filepath = bpy.path.abspath(scene.render.filepath or "//")
            output = scene.render.frame_path(frame=frames[0])
        finals = [(None, output)]
    else:
        finals = _image_finals(scene, output, frames)
    for _frame, final in finals:
        outputs.check(final, "output", if_exists)
    blend = _blend_path(args.save_blend)
    if blend:
        if blend in {f for _, f in finals}:
            raise CliError(f"--save-blend {args.save_blend} is also the image output")
        outputs.check(blend, "--save-blend file", if_exists)
    for obj in volumes:
        if args.grid is not None:
            obj.data.mida.grid_name = args.grid
        if args.samples_per_voxel is not None:
            obj.data.mida.sample_rate = args.samples_per_voxel
    _check_volumes(volumes)
    first = _first_volume(args, volumes)
    labels_mode = None
    if args.labels:
        labels_mode = _add_labels(args, first, labels_folder)
    for obj in volumes:
        # --labels gives the labels' region of its volume (the first) a mode of its own
        changes = style_changes(args, fresh=ext == ".vdb", labels_mode=labels_mode if obj == first else None)
        both_ranges = all("range" in changes[region] for region in changes)
        if not obj.data.mida.ranges_initialized and not both_ranges:
            # before the options, so that a range given for one region leaves the other its default
            error = set_ranges_from_histogram(obj.data)
            if error:
                raise CliError(f"{obj.name}: {error}")
        apply_style_arguments(obj, changes)
        _check_label_modes(obj, changes)
    if args.cuts:
        _add_cuts(first, args.cuts, args.cap)
    if args.slices is not None:
        _add_slices(first, args.slices)
    if args.render_samples is not None:
        _set_render_samples(scene, volumes, args.render_samples)
    _apply_view_transform(args, scene)
    if args.size:
        scene.render.resolution_x, scene.render.resolution_y = args.size
        scene.render.resolution_percentage = 100
    width, height = _render_size(scene.render)
    if max(width, height) > MAX_IMAGE_SIDE:
        raise CliError(f"the image would be {width} x {height} pixels; at most {MAX_IMAGE_SIDE} a side "
                       "(use --size)")
    if is_video and (width % 2 or height % 2):
        raise CliError(f"H.264 needs an even width and height, got {width} x {height} (use --size)")
    if args.precision:
        scene.mida.texture_format = args.precision
    for obj in volumes:
        if not obj.hide_render:
            check_drawable(obj, scene.mida.texture_format)
    if args.transparent:
        scene.render.film_transparent = True
    if settings_multilayer(scene) and ext == ".vdb":
        for layer in scene.view_layers:     # every pass the engine has
            layer.use_pass_z = True
    _place_camera(args, scene, volumes, ext)
    _apply_color_mode(scene)
    if is_video and scene.render.film_transparent:
        _warn("H.264 has no alpha; the transparent background is written black")
    if blend:
        save_blend(outputs, blend, scene, if_exists)
    _skip_envelope_tessellation(scene)
    if bpy.app.background:
        # Nobody sees a viewport here: keeping the volumes out of the viewport depsgraph
        # stops Blender loading its own copy of every grid (render visibility is unchanged).
        for obj in volumes:
            obj.hide_viewport = True
    if is_video:
        _render_video(outputs, scene, frames, finals[0][1], if_exists)
    else:
        for frame, final in finals:
            if frames:
                scene.frame_set(frame)
            _render_to(outputs, scene, final, if_exists)
            if frames and frames[1] > frames[0]:
                _frame_progress(frame, frames)
    outputs.publish()
    if is_video:
        print(f"mida_paint: wrote {finals[0][1]} (H.264, frames {frames[0]}-{frames[1]})")
    elif frames:
        print(f"mida_paint: rendered frames {frames[0]}-{frames[1]} to {finals[0][1]} ... {finals[-1][1]}")
    else:
        print(f"mida_paint: wrote {finals[0][1]}")
    if blend:
        print(f"mida_paint: saved {blend}")


def _first_volume(args, volumes):
    """The volume --cut, --slices and --labels address: the scene's first; CliError where there is none."""
    asked = [flag for flag, given in (("--cut", args.cuts), ("--slices", args.slices is not None),
                                      ("--labels", args.labels)) if given]
    if asked and not volumes:
        raise CliError(f"{asked[0]} needs a volume in the scene")
    return volumes[0] if volumes else None


def _labels_drawing_mode():
    """The registered mode that draws labels in their colours (Mode.draws_labels), or None."""
    from .. import modes
    return next((name for name, mode in modes.MODES.items() if mode.draws_labels), None)


def _add_labels(args, obj, folder):
    """--labels FILE: its labels on the volume's list (label_ops.add_map_labels) and the labels as the
    inside region. A map .vdb is read where it is; a segmentation is imported onto the volume's
    voxels as `import --labels-for` does (label_io.import_label_map), into folder, which the run
    removes. Returns the mode to draw the labels' region in (None: the inside style stays)."""
    from ..segmentation import label_io
    from . import label_ops
    path = os.path.abspath(args.labels)
    if not os.path.isfile(path):
        raise CliError(f"--labels: {'not a regular file' if os.path.exists(path) else 'file not found'}: "
                       f"{args.labels}")
    if path.lower().endswith(".vdb"):
        try:
            label_ops.add_label_map_file(obj, path)
        except label_ops.LabelError as exc:
            raise CliError(f"--labels: {exc}") from None
    else:
        if args.save_blend:
            raise CliError(f"--labels {os.path.basename(path)} is imported for this run only, and the saved .blend "
                           "would lose it: import it first (import SEG --labels-for SCAN.vdb) and give --labels "
                           "MAP.vdb")
        scan = snapshot.volume_file(obj.data)
        result = label_io.import_label_map(volume_cache.bundled_openvdb(), path, scan,
                                           os.path.join(folder, "labels.vdb"), grid_name=obj.data.mida.grid_name,
                                           if_exists="ERROR")
        for warning in result.warnings:
            _warn(warning)
        if not result.labels:
            raise CliError(f"--labels: {os.path.basename(path)} holds no label")
        label_ops.add_map_labels(obj, result)
    obj.data.mida.region_source = 'LABELS'
    return _labels_drawing_mode()


def _check_label_modes(obj, changes):
    """CliError where an option chose a mode that draws labels for a volume without any."""
    from .. import modes
    if obj.hide_render or len(obj.data.mida.labels):
        return
    for region, options in changes.items():
        if "mode" in options and modes.MODES[options["mode"]].draws_labels:
            raise CliError(f"{_region_flag(region, 'mode')} {options['mode']}: {obj.name} has no labels to draw "
                           "(give --labels FILE)")


def _object_box(obj):
    """(corners, lo, hi): the 8 corners of the volume's voxel box (voxel edges) in its own coordinates
    and their bounds."""
    grid = loaded_volume(obj).grid
    corners = framing.box_corners(grid.index_to_object, grid.shape)
    return corners, corners.min(axis=0), corners.max(axis=0)


def _add_cuts(obj, cuts, cap):
    """--cut: an Empty for each, parented to the volume and placed in its own coordinates, cutting it
    through cutter_ops.add_cutter (the operator's function). CliError for more cutters than the frame
    holds, or a cut that hides the whole volume (a black image)."""
    from mathutils import Matrix
    from .cutter_ops import add_cutter, new_cutter_empty
    if len(obj.mida_cut.cutters) + len(cuts) > MAX_CUTTERS:
        raise CliError(f"--cut: {obj.name} has {len(obj.mida_cut.cutters)} cutters; at most {MAX_CUTTERS} in all")
    corners, lo, hi = _object_box(obj)
    for number, (shape, invert, values) in enumerate(cuts, 1):
        basis, size = _cut_basis(shape, values, hi - lo)
        if _hides_everything(shape, invert, values, corners, lo, hi):
            raise CliError(f"--cut {'crop' if invert else shape.lower()} {' '.join(f'{v:g}' for v in values)} "
                           f"hides the whole of {obj.name} (its box: {_box_text(lo, hi)})")
        empty = new_cutter_empty(obj, f"{obj.name} CLI Cutter {number}", shape, size)
        empty.parent = obj       # placed in the volume's own coordinates, and following it
        empty.matrix_parent_inverse = Matrix.Identity(4)
        empty.matrix_basis = Matrix(basis.tolist())
        try:
            entry = add_cutter(obj, shape, empty)
        except ValueError as exc:
            raise CliError(f"--cut: {exc}") from None
        entry.invert = invert
        if cap:
            entry.cap = CAP_VALUES[cap]


def _translation(offset):
    m = np.eye(4)
    m[:3, 3] = offset
    return m


def _cut_basis(shape, values, extent):
    """(the Empty's matrix in the volume's coordinates, its display size) for a --cut: a plane's local Z
    along its normal through its nearest point to the origin; a box's unit cube scaled onto the box."""
    if shape == "PLANE":
        length = np.linalg.norm(values[:3])
        normal = values[:3] / length
        # two axes across the normal: the world axis least along it, crossed twice
        helper = np.eye(3)[int(np.argmin(np.abs(normal)))]
        x_axis = np.cross(helper, normal)
        x_axis /= np.linalg.norm(x_axis)
        m = np.eye(4)
        m[:3, 0], m[:3, 1], m[:3, 2] = x_axis, np.cross(normal, x_axis), normal
        m[:3, 3] = normal * (values[3] / length)
        return m, float(0.5 * np.max(extent))
    lo, hi = values[:3], values[3:]
    return _translation(0.5 * (lo + hi)) @ np.diag([*(0.5 * (hi - lo)), 1.0]), 1.0


def _hides_everything(shape, invert, values, corners, lo, hi):
    """Whether the cut hides every voxel of the volume's box (corners: its 8 corners, lo and hi their
    bounds; each shape is convex, so it holds the box where it holds the corners)."""
    if shape == "PLANE":
        return bool(np.all(corners @ values[:3] < values[3]))
    if invert:      # keeps only the crop box: nothing where it misses the volume's bounds
        return bool(np.any(values[3:] <= lo) or np.any(values[:3] >= hi))
    return bool(np.all((corners >= values[:3]) & (corners <= values[3:])))


def _box_text(lo, hi):
    return ", ".join(f"{axis} {a:.4g} to {b:.4g}" for axis, a, b in zip("xyz", lo, hi))


def _add_slices(obj, point):
    """--slices [X Y Z]: the three orthogonal slices through the point of the volume's own coordinates
    (default: its box's centre) through slice_ops.add_orthogonal_slices (the operator's function).
    CliError for a point outside the volume's box."""
    from ..volume import slicing
    from .slice_ops import add_orthogonal_slices
    corners, lo, hi = _object_box(obj)
    local = np.asarray(point, np.float64) if point else corners.mean(axis=0)
    grid = loaded_volume(obj).grid
    if not slicing.inside_box(grid.index_to_object, grid.shape, local):
        raise CliError(f"--slices {' '.join(f'{v:g}' for v in local)} lies outside {obj.name} (its box: "
                       f"{_box_text(lo, hi)})")
    world = (np.array(obj.matrix_world, np.float64) @ np.append(local, 1.0))[:3]
    try:
        add_orthogonal_slices(bpy.context, obj, world)
    except slicing.SliceError as exc:
        raise CliError(f"--slices: {obj.name}: {exc}") from None


def _set_render_samples(scene, volumes, samples):
    """--render-samples; CliError where every sample would be the same frame (no jitter, no Monte Carlo
    style: the registry's takes_samples, as the engine asks)."""
    from .. import modes
    styles = [getattr(o.data.mida, region) for o in volumes if not o.hide_render for region in ("outside", "inside")]
    if not modes.takes_samples(styles, scene.mida.use_jitter):
        raise CliError("--render-samples changes nothing: the scene's jitter is off and no style is path-traced, so "
                       "every sample would be the same frame")
    scene.mida.render_samples = samples


def _apply_view_transform(args, scene):
    """--view-transform and --exposure; without --view-transform the transform follows the styles where
    MIDA Paint chose it (a .vdb's scene, a .blend it saved), and a .blend's own stays."""
    if args.view_transform == "auto":
        view_transform.set_by_styles(scene)
    elif args.view_transform:
        try:
            view_transform.set_by_user(scene, args.view_transform)
        except ValueError as exc:
            raise CliError(f"render: argument --view-transform: {exc}") from None
    else:
        view_transform.follow_styles(scene)
    if args.exposure is not None:
        scene.view_settings.exposure = args.exposure


def _skip_envelope_tessellation(scene):
    """The engine bakes the envelope's field from its elements and never uses Blender's mesh of the
    envelope MetaBall, which Blender tessellates at the render resolution on every render.render()
    and on every frame where an element moves: 0.3-0.5 s a frame with 200 elements
    (docs/benchmarks.md, per-frame cost). The coarsest resolution leaves nothing to tessellate;
    the saved .blend (--save-blend, staged before) keeps the user's setting."""
    for obj in scene.objects:
        if obj.type == 'META' and getattr(obj.data, "mida_envelope", False):
            obj.data.render_resolution = obj.data.bl_rna.properties["render_resolution"].hard_max


def settings_multilayer(scene):
    return scene.render.image_settings.media_type == 'MULTI_LAYER_IMAGE'


def _place_camera(args, scene, volumes, ext):
    """--turntable: a keyframed turntable (mida.flythrough); --orbit or a .vdb: one orbit camera."""
    if args.turntable:
        if not volumes:
            raise CliError("--turntable needs a volume in the scene")
        from .flythrough_ops import FlythroughError, make_flythrough
        azimuth, elevation = args.orbit or DEFAULT_ORBIT
        try:
            make_flythrough(bpy.context, 'TURNTABLE', 1, args.turntable, volume=volumes[0].name, fov=FOV_DEG,
                            elevation=elevation, start_angle=azimuth)
        except FlythroughError as exc:
            raise CliError(str(exc)) from None
    elif args.orbit or ext == ".vdb":
        if not volumes:
            raise CliError("--orbit needs a volume in the scene")
        place_orbit_camera(volumes[0], *(args.orbit or DEFAULT_ORBIT))
    else:
        reframe_placed_camera(scene)
    if scene.camera is None:
        raise CliError("the scene has no camera (use --orbit to place one)")


def _print_progress():
    """A progress callback printing every tenth of the way, 100% included."""
    last = [-1]

    def report(fraction):
        step = int(fraction * 10 + 1e-9)
        if step > last[0]:
            last[0] = step
            print(f"mida_paint: {step * 10}%", file=sys.stderr, flush=True)
    return report


def list_series(source, allow_external_files=False):
    from ..volume.importers import dicom
    for info in dicom.list_series(source, options=ReadOptions(allow_external_files=allow_external_files)):
        # columns x rows x slices: the [i, j, k] order the import's "wrote" line reports
        print(f"{info.uid}\t{info.modality}\t{info.columns} x {info.rows} x {info.slice_count}\t"
              f"{info.description}")


def import_scan(args):
    if args.labels_for:
        return import_label_map(args)
    if args.color_table:
        raise CliError("--color-table names the labels of a label map; give --labels-for SCAN.vdb")
    source = os.path.abspath(args.input)
    fmt = detect.detect_format(source)
    if args.list_series:
        if fmt != detect.DICOM:
            raise CliError("--list-series is for DICOM input")
        list_series(source, args.allow_external_files)
        return
    if args.output:
        if not args.output.lower().endswith(".vdb"):
            raise CliError(f"the output must be a .vdb file: {args.output}")
        folder, name = os.path.split(os.path.abspath(args.output))
        stem = name[:-len(".vdb")]
    else:
        folder, stem = os.path.dirname(os.path.normpath(source)), importing.scan_stem(source)
    if_exists = "OVERWRITE" if args.overwrite else "ERROR"
    out_path = importing.output_path(folder, stem, if_exists)
    outputs = Outputs([source])
    try:
        outputs.check(out_path, "output", if_exists)
        blend = _blend_path(args.save_blend)
        if blend:
            if safe_write.same_file(blend, out_path) or blend == out_path:
                raise CliError(f"--save-blend {args.save_blend} is also the .vdb output")
            outputs.check(blend, "--save-blend file", if_exists)
        options = ReadOptions(series_uid=args.series, time_index=args.time, raw=RawLayout(
            tuple(args.raw_shape or (0, 0, 0)), args.raw_type, "big" if args.raw_big_endian else "little",
            tuple(args.raw_spacing), args.raw_header),
            allow_external_files=args.allow_external_files, orientation=args.orientation)
        job = importing.ImportJob(volume_cache.bundled_openvdb(), source, out_path, options, fmt,
                                  on_progress=_print_progress(), if_exists=if_exists)
        result = job.run()
        outputs.published.append(result.vdb_path)
        if blend:
            _save_import_blend(outputs, result, blend, source, args)
        outputs.publish()
    except BaseException:
        outputs.rollback()
        raise
    for warning in result.warnings:
        _warn(warning)
    units = f" {result.units}" if result.units else ""
    print(f"mida_paint: wrote {result.vdb_path} ({result.modality or 'unknown modality'}, "
          f"{' x '.join(map(str, result.shape))} voxels, {' x '.join(f'{s:.4g}' for s in result.spacing)} mm, "
          f"values {result.value_range[0]:g} to {result.value_range[1]:g}{units})")
    if blend:
        print(f"mida_paint: saved {blend}")


def import_label_map(args):
    """`import SEG --labels-for SCAN.vdb`: the segmentation as a label map on the scan's voxels."""
    from ..segmentation import label_io
    source, scan = os.path.abspath(args.input), os.path.abspath(args.labels_for)
    for option in ("save_blend", "list_series", "raw_shape"):
        if getattr(args, option):
            raise CliError(f"{_flag(option)} is for scans, not for label maps (--labels-for)")
    if args.output and not args.output.lower().endswith(".vdb"):
        raise CliError(f"the output must be a .vdb file: {args.output}")
    out_path = os.path.abspath(args.output) if args.output else label_io.label_map_path(scan, source)
    if_exists = "OVERWRITE" if args.overwrite else "ERROR"
    outputs = Outputs([source, scan] + ([args.color_table] if args.color_table else []))
    try:
        outputs.check(out_path, "output", if_exists)
        options = ReadOptions(time_index=args.time, allow_external_files=args.allow_external_files,
                              orientation=args.orientation)
        report = _print_progress()
        result = label_io.import_label_map(volume_cache.bundled_openvdb(), source, scan, out_path,
                                           args.color_table, options, if_exists=if_exists,
                                           progress=lambda done, total: report(done / total if total else 1.0))
        outputs.published.append(result.vdb_path)      # written under its name: nothing is staged
    except BaseException:
        outputs.rollback()
        raise
    for warning in result.warnings:
        _warn(warning)
    names = ", ".join(lb.name for lb in result.labels[:5]) + (", ..." if len(result.labels) > 5 else "")
    print(f"mida_paint: wrote {result.vdb_path} (label map for {os.path.basename(scan)}: {len(result.labels)} "
          f"label{'s' if len(result.labels) != 1 else ''} named from {result.names_from}: {names})")


def _save_import_blend(outputs, result, blend, source, args):
    """The imported volume in a new scene, framed by the camera `render` places for a .vdb."""
    bpy.ops.wm.read_homefile(use_empty=True)
    scene = bpy.context.scene
    scene.render.engine = 'MIDA'
    obj = add_volume_object(bpy.context, result, args.scale, args.scanner_position, source=source)
    view_transform.set_by_styles(scene)
    try:        # relative to the .blend, so the pair travels to a farm
        obj.data.filepath = "//" + os.path.relpath(result.vdb_path, os.path.dirname(blend)).replace(os.sep, "/")
    except ValueError:      # another drive on Windows
        pass
    entry = volume_cache.get(result.vdb_path, result.grid_name)       # framed by what its window shows
    if entry.error:
        place_orbit_camera(obj, *DEFAULT_ORBIT, box=(result.index_to_patient, result.shape))
    else:
        place_orbit_camera(obj, *DEFAULT_ORBIT, entry=entry)
    save_blend(outputs, blend, scene, "OVERWRITE" if args.overwrite else "ERROR", relative_remap=False)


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
