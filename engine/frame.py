"""The one frame renderer, shared by final renders and the Rendered viewport.

A frame is a rect of a full image: the volumes are ray-marched back to front,
each pass compositing over the result of the passes behind it (ping-pong
between two targets), starting from the background. Output: premultiplied
RGBA and the view depth of the first visible sample.
"""

from dataclasses import dataclass

import numpy as np

from .. import gpu_shaders, modes
from ..modes import shading as mode_shading
from ..modes import light_extents
from ..envelope import field
from .. import constants
from ..reference import cut_normals
from ..reference import cutters as reference_cutters
from ..constants import LUT_SIZE, MAX_SCREEN_STROKES, MAX_SLICES, PEEL_LAYERS
from ..volume import macro
from ..volume.sampling import field_search_step
from . import drawable, envelope_gpu, illumination, meshes, status, volume_bricks, volume_cache, world_texture


@dataclass
class FrameView:
    view: np.ndarray          # world -> view
    proj: np.ndarray          # view -> clip
    full_size: tuple          # (width, height) of the whole image
    rect: tuple               # (x, y, width, height) of the part drawn now
    camera_view_proj: np.ndarray = None   # scene camera, for the 2D envelope; None: no 2D envelope
    sample: int = 0           # index of this frame in an accumulation of jittered frames (its jitter)


@dataclass
class ResolvedVolume:
    draw: object              # snapshot.VolumeDraw
    entry: object             # volume_cache.CachedVolume
    index_to_world: np.ndarray
    outside: object
    inside: object
    labels: object = None     # volume_cache.LabelRegion where the shown labels are the inside region
    bricks: object = None     # volume.bricks.BrickPlan: the textures the voxels are uploaded as
    label_colours: object = None   # volume_cache.LabelColours where a style draws the labels in their colours
    mesh_medium: object = None     # illumination.MeshMedium where a region traces the ray and meshes cast
    inside_possible: bool = True   # an inside region can exist (an envelope, the labels, an INSIDE cutter,
                                   # the 2D envelope): else the march compiles the outside style alone

    @property
    def march_styles(self):
        """(outside, inside) as the march draws them: without an inside region the inside style is the
        outside's, so that nothing of a style no sample can take is compiled in or seen in the cells
        (llvmpipe pays for the code; a shaded inside style cost a cut frame 0.2x of plain DVR)."""
        return (self.outside, self.inside if self.inside_possible else self.outside)


def resolve(snapshot, report_error, with_gpu=True):
    """Load (or find cached) voxels for each volume; volumes that fail are reported and skipped."""
    resolved = []
    screen = getattr(snapshot, "screen", None)
    screen_strokes = screen is not None and len(screen.strokes) > 0
    for draw in snapshot.volumes:
        entry = volume_cache.get(draw.path, draw.grid_name, with_gpu_buffer=with_gpu)
        if entry.error:
            report_error(draw.name, entry.error)
            continue
        outside, inside = draw.outside, draw.inside
        if not draw.ranges_initialized:
            lo, hi = entry.default_range
            outside.low = inside.low = lo
            outside.high = inside.high = hi
            outside.iso_value = inside.iso_value = 0.5 * (lo + hi)
        labels = None
        if getattr(draw, "labels", ()):
            labels = volume_cache.label_region(entry, draw.labels)
            if labels.error:
                report_error(draw.name, labels.error)      # drawn without the labels' region
                labels = None
        possible = draw.envelope is not None or labels is not None or screen_strokes or \
            any(c.action == "INSIDE" for c in getattr(draw, "cutters", ()))
        colours = None
        if any(modes.of_style(style).draws_labels for style in ((outside, inside) if possible else (outside,))):
            colours = volume_cache.label_colours(entry, getattr(draw, "label_table", ()))
            if isinstance(colours, str):
                report_error(draw.name, colours)      # drawn without the labels' colours
                colours = None
        plan = volume_bricks.plan_for(entry, snapshot.texture_format)
        index_to_world = draw.object_matrix @ entry.grid.index_to_object
        black = drawable.note(entry.grid, (outside, inside), snapshot.texture_format, index_to_world)
        notes = [n for n in (black, entry.note, volume_bricks.note(entry, plan, snapshot.texture_format)) if n]
        if notes:
            status.set_note(draw.name, " ".join(notes))
        resolved.append(ResolvedVolume(draw, entry, index_to_world, outside, inside, labels, plan,
                                       label_colours=colours, inside_possible=bool(possible)))
    return resolved


_inverses = {}


def inverse(matrix):
    """np.linalg.inv of a 4x4 matrix, remembered for the few matrices of the last frames: the bands
    and samples of a frame share their view and volume matrices, and a LAPACK call costs more than
    the lookup (1 ms each on llvmpipe's busy cores)."""
    key = (matrix.dtype.str, matrix.shape, matrix.tobytes())
    found = _inverses.get(key)
    if found is None:
        if len(_inverses) >= 16:
            _inverses.clear()
        found = _inverses[key] = np.linalg.inv(matrix)
        found.flags.writeable = False
    return found


def march_parameters(index_to_world, sample_rate):
    """World step and opacity exponent: the step is the smallest voxel edge / rate."""
    voxel_edge = float(np.linalg.norm(index_to_world[:3, :3], axis=0).min())
    step = voxel_edge / sample_rate
    return step, step / voxel_edge


def visible_intervals(styles):
    """The value intervals (low, high) some of the styles can see, in order (a style that draws the labels
    in their colours sees the cells near them instead: label_cells)."""
    return tuple((low, high) for style in styles if not modes.of_style(style).draws_labels
                 for low, high in modes.of_style(style).visible_intervals(style))


def label_cells(vol):
    """(key, bool cells) of the macro cells near a shown label where a style of the volume draws the labels
    in their colours (Mode.draws_labels), else None."""
    colours = vol.label_colours
    return None if colours is None else (colours.cells_key, colours.cells)


def visible_box(entry, dims, styles, label_cells=None):
    """Index-space box [lo, hi] of the macro cells some style can see (a value of their [min, max]
    lies in one of its mode's visible intervals); lo > hi when none.

    Cell lookups clamp positions into [0, n - 1], so the outermost cells reach
    to the box faces, as in the shader's cell_of. Remembered on the entry per intervals (every
    frame asks; the mask is 1.9 ms on a 512 x 512 x 61 CT's cells).
    """
    key = (visible_intervals(styles), tuple(dims)) + ((label_cells[0],) if label_cells is not None else ())
    box = entry.visible_boxes.get(key)
    if box is None:
        if len(entry.visible_boxes) >= 16:
            entry.visible_boxes.clear()
        box = entry.visible_boxes[key] = _visible_box(entry, dims, key[0],
                                                      label_cells[1] if label_cells is not None else None)
    return box


def _visible_box(entry, dims, intervals, also_seen=None):
    cells = entry.cells
    mask = macro.visible_cells(cells, intervals)
    if also_seen is not None:
        mask = mask | also_seen
    if not mask.any():
        return [1.0, 1.0, 1.0, 0.0], [0.0, 0.0, 0.0, 0.0]
    lo, hi = [], []
    for axis, size in enumerate(entry.cell_size):
        used = np.flatnonzero(mask.any(axis=tuple(a for a in range(3) if a != axis)))
        first, last = int(used[0]), int(used[-1])
        # a 1e-3 voxel margin keeps boundary samples that rounding could push out
        lo.append(-0.5 if first == 0 else first * size - 1e-3)
        hi.append(dims[axis] - 0.5 if last == cells.shape[axis] - 1 else (last + 1) * size + 1e-3)
    return [*lo, 0.0], [*hi, 0.0]


def cap_box(vol, dims, cutter):
    """An index-space box (lo, hi) holding every point a cutter's cap can be drawn at, or None: where its
    surface crosses the cells holding a value at or above its grey window's low end (a ramp cap draws
    only where a style sees the value, in the visible box, or greyscale where the style has no ramp)."""
    key = (("cap", cutter.cap_low), tuple(dims))
    cells = vol.entry.visible_boxes.get(key)
    if cells is None:
        if len(vol.entry.visible_boxes) >= 16:
            vol.entry.visible_boxes.clear()
        cells = vol.entry.visible_boxes[key] = _visible_box(vol.entry, dims, ((cutter.cap_low, np.inf),))
    return reference_cutters.surface_box(cutter, vol.index_to_world, cells[0], cells[1])


def _union_box(box, other):
    """The index-space box holding two (lo > hi: an empty one; other None: none)."""
    if other is None:
        return box
    if np.any(np.asarray(box[0][:3]) > np.asarray(box[1][:3])):
        return other
    return np.minimum(box[0][:3], other[0][:3]), np.maximum(box[1][:3], other[1][:3])


def march_rect(index_to_world, box_lo, box_hi, view):
    """The part of view.rect (x, y, width, height, in the rect's pixels) whose rays can meet the
    index-space box [box_lo, box_hi]: the bounding rectangle of its projected corners with a
    margin of 2 pixels; (0, 0, 0, 0) for an empty box; None (the whole rect) where a corner lies
    behind the eye, as its projection then bounds nothing."""
    lo, hi = np.asarray(box_lo, float)[:3], np.asarray(box_hi, float)[:3]
    if np.any(lo > hi):
        return (0, 0, 0, 0)
    corners = np.array([[(lo, hi)[(c >> a) & 1][a] for a in range(3)] + [1.0] for c in range(8)])
    clip = corners @ (view.proj @ view.view @ index_to_world).T
    if np.any(clip[:, 3] <= 1e-9):
        return None
    # pixel p's ray goes through its centre, full-image coordinate p + 0.5
    centres = (clip[:, :2] / clip[:, 3:4] + 1.0) * 0.5 * np.asarray(view.full_size, float) - 0.5
    x, y, width, height = view.rect
    first = np.maximum(np.floor(centres.min(axis=0)) - 2 - (x, y), 0).astype(int)
    last = np.minimum(np.ceil(centres.max(axis=0)) + 2 - (x, y), (width - 1, height - 1)).astype(int)
    if np.any(last < first):
        return (0, 0, 0, 0)
    return (int(first[0]), int(first[1]), int(last[0] - first[0] + 1), int(last[1] - first[1] + 1))


def screen_stroke_count(snapshot, view):
    """Strokes of the 2D envelope this view draws (none without the scene camera's frame)."""
    if snapshot.screen is None or view.camera_view_proj is None:
        return 0
    return min(len(snapshot.screen.strokes), MAX_SCREEN_STROKES)


def screen_uniforms(screen, camera_view_proj, aspect, last_pass):
    strokes = np.zeros((MAX_SCREEN_STROKES, 4))
    if screen is None or camera_view_proj is None:
        return np.eye(4), [0.0, 0.0, aspect, 0.0], [0.0] * 4, [0.0] * 4, strokes
    n = min(len(screen.strokes), MAX_SCREEN_STROKES)
    strokes[:n] = screen.strokes[:n]
    return (camera_view_proj, [float(n), screen.threshold, aspect, 1.0 if last_pass else 0.0],
            [*screen.color, screen.opacity], [1.0 if screen.show_edges else 0.0, 0.0, 0.0, 0.0], strokes)


def pack_uniforms(vol, view, snapshot, last_pass=False, field_shape=None, mesh_layers=0, has_meshes=False,
                  box=None):
    """The MidaFrame uniform block (gpu_shaders/mida_frame.glsl) as float32; box: the volume's
    visible_box when the caller has it.

    vol None: a pass without a volume, which only composites the meshes."""
    if vol is None:
        return _mesh_only_uniforms(view, snapshot, mesh_layers)
    grid = vol.entry.grid
    step, exponent = march_parameters(vol.index_to_world, vol.draw.sample_rate)
    world_to_index = inverse(vol.index_to_world)
    ndc_to_world = inverse(view.proj @ view.view)
    dims = np.array(grid.shape, dtype=np.float64)
    diagonal = float(np.linalg.norm(vol.index_to_world[:3, :3] @ dims))
    max_steps = int(np.ceil(diagonal / step)) + 2
    data_range = (grid.value_min, grid.value_max)
    env = vol.draw.envelope
    field_march = [1.0, 0.0, 0.0, 0.0]
    if env is not None and field_shape is not None:
        envelope = [*field_shape, env.threshold]
        envelope_color = [*env.color, env.opacity]
        search_step = field_search_step(vol.index_to_world, grid.shape, field_shape, step)
        field_march = [search_step, float(np.ceil(diagonal / search_step)) + 2, 0.0, 0.0]
    else:
        envelope, envelope_color = [1.0, 1.0, 1.0, 0.0], [0.0] * 4
    # samples only where some style sees something; the envelope's crossings (and so its surface)
    # are searched along the whole ray independently of this box
    if box is None:
        box = visible_box(vol.entry, dims, vol.march_styles, label_cells(vol))
    world_to_camera, screen, screen_color, screen_flags, strokes = screen_uniforms(
        snapshot.screen, view.camera_view_proj, snapshot.frame_aspect, last_pass)
    x, y, _, _ = view.rect
    return gpu_shaders.pack_block(_LAYOUT, dict(
        **_region_members("outside", vol.outside, data_range), **_region_members("inside", vol.march_styles[1], data_range),
        ndc_to_world=ndc_to_world, world_to_index=world_to_index, world_to_camera=world_to_camera,
        view_z_row=view.view[2], dims=[*dims, max_steps],
        march=[step, exponent, 1.0 if snapshot.use_jitter else 0.0, float(snapshot.frame)],
        sampling=[float(view.sample), 0.0, 0.0, 0.0],
        pixels=[x, y, view.full_size[0], view.full_size[1]],
        cells=[*vol.entry.cells.shape[:3], 0.0], cell_edges=[*vol.entry.cell_size, 0.0],
        visible_lo=box[0], visible_hi=box[1], **_brick_members(vol.bricks, dims),
        envelope=envelope, envelope_color=envelope_color, field_march=field_march,
        screen=screen, screen_color=screen_color, screen_flags=screen_flags,
        meshes=[mesh_layers, 1.0 if last_pass else 0.0, 1.0, 1.0 if has_meshes else 0.0],
        background=background_rgba(snapshot) if last_pass else (0.0, 0.0, 0.0, 0.0),
        world=[*getattr(snapshot, "background", (0.0, 0.0, 0.0))[:3], 1.0],   # a path tracer's environment
        strokes=strokes, **mode_shading.light_uniforms(getattr(snapshot, "lights", ())),
        cut_normals=cut_normal_member(vol, env is not None and field_shape is not None),
        **light_extents.members(getattr(snapshot, "lights", ())), **_cutter_members(vol),
        **_slice_members(vol, view), label_shown=label_shown_member(vol)))


def label_shown_member(vol):
    """The block's label_shown flags (gpu_shaders/modes/labels.glsl label_shown): the colour table's
    labels whose opacity is above 0, by number; none without the Label Colours mode's map."""
    shown = np.zeros(constants.LABEL_SHOWN_ROWS * 4)
    if vol.label_colours is not None:
        opacity = np.asarray(vol.label_colours.table)[:, 3]
        shown[:len(opacity)] = opacity > 0.0         # row 0 (no label) is zero
    return shown


_LAYOUT = gpu_shaders.frame_layout()
_SLICE_ROWS = ("slice_x", "slice_y", "slice_z", "slice_style", "slice_flags")


def _slice_members(vol, view):
    """The block's slice members (slices.glsl) of the volume's first MAX_SLICES slices: the rows of
    each one's world -> rectangle matrix, its window (a ramp source: its style's range, where the
    style's mode has a ramp; else the greyscale window), opacity, source, flags and the camera's side."""
    from ..volume import slicing
    members = {name: np.zeros((MAX_SLICES, 4)) for name in _SLICE_ROWS}
    drawn = tuple(getattr(vol.draw, "slices", ()))[:MAX_SLICES]
    ramps = modes.lut_rows(vol.outside, vol.inside) if any(s.source != 'GREY' for s in drawn) else None
    for i, s in enumerate(drawn):
        to_plane = slicing.world_to_plane(s.frame)
        members["slice_x"][i], members["slice_y"][i], members["slice_z"][i] = to_plane[:3]
        low, high, source = s.low, s.high, 0.0
        row = {'OUTSIDE': 0, 'INSIDE': 1}.get(s.source)
        if row is not None and ramps[row].any():
            style = (vol.outside, vol.inside)[row]
            low, high, source = style.low, style.high, 1.0 + row
        members["slice_style"][i] = (low, 1.0 / max(high - low, 1e-30), s.opacity, source)
        members["slice_flags"][i] = (float(s.nearest), float(s.cut), slicing.camera_side(to_plane, view.view,
                                                                                         view.proj), 0.0)
    return dict(slices=[float(len(drawn)), 0.0, 0.0, 0.0], **members)


def _cutter_members(vol):
    """The volume's cutters in the block (gpu_shaders/cutters.glsl): its first MAX_CUTTERS."""
    found = tuple(getattr(vol.draw, "cutters", ()))[:constants.MAX_CUTTERS]
    regions_cut = region_cut(vol)
    matrices, params = reference_cutters.block_rows(found)
    caps = np.zeros((constants.MAX_CUTTERS, 4))
    for i, c in enumerate(found):
        width = c.cap_high - c.cap_low
        caps[i] = [0.0, c.cap_low, 1.0 / width if width > 0 else 0.0, float(cut_normals.cutter_counts(
            c, regions_cut))]       # w: its surface's normal shades the samples next to it
    ramps = [0.0, 0.0]
    if any(c.caps and c.cap == "RAMP" for c in found):     # a ramp cap reads the style's ramp where it has one
        ramps = [float(modes.of_style(s).lut is not None and modes.of_style(s).lut(s) is not None)
                 for s in (vol.outside, vol.inside)]
    return dict(cutters=[float(len(found)), *ramps, 0.0], cutter_matrix=matrices, cutter_params=params,
                cutter_cap=caps)


def region_cut(vol):
    """Whether the envelopes' surfaces are cuts whose normals shade (reference/cut_normals.py): the
    volume's envelope_consistent_normals, and its regions drawn differently."""
    return bool(getattr(vol.draw, "consistent_normals", True)) and cut_normals.styles_cut(*vol.march_styles)


def cut_normal_member(vol, with_envelope):
    """The frame's cut_normals member (cut_normals.glsl): the layer's width (world units), 1 where the 3D
    envelope cuts, 1 where the 2D envelope does (where it has strokes), 0."""
    cut = region_cut(vol)
    return [cut_normals.layer_width(vol.index_to_world), float(cut and with_envelope), float(cut), 0.0]


def cut_normal_defines(vol, defines):
    """WITH_CUT_NORMALS where a style shades in shade_sample (WITH_SHADING) with the gradient's normal and
    an envelope or a cutter cuts."""
    if vol is None:
        return {}
    shaded = "WITH_SHADING" in defines and any(
        modes.of_style(s).shading is not None and modes.of_style(s).shading.shaded(s) for s in vol.march_styles)
    cut = region_cut(vol)
    cuts = (cut and ("WITH_ENVELOPE" in defines or "WITH_SCREEN" in defines)) or any(
        cut_normals.cutter_counts(c, cut) for c in tuple(getattr(vol.draw, "cutters", ()))[:constants.MAX_CUTTERS])
    return gpu_shaders.cut_normal_defines(shaded, cuts)


def cutter_defines(vol):
    """The ray march defines of the volume's cutters: events where some cutter makes holes or shapes the
    inside region, caps where some caps (planes and inverted shapes that only hide clip the rays' intervals)."""
    found = tuple(getattr(vol.draw, "cutters", ()))[:constants.MAX_CUTTERS]
    return gpu_shaders.cutter_defines(found, any(c.action == "INSIDE" or c.makes_holes for c in found),
                                      any(c.caps for c in found))


def _brick_members(plan, dims):
    if plan is None:        # one texture
        return dict(bricks=[*dims, 0.0], brick_counts=[1.0, 1.0, 1.0, 1.0])
    return dict(bricks=[*plan.stride, 0.0], brick_counts=[*plan.counts, plan.count])


def _region_members(region, style, data_range):
    """The block members of a region ("outside", "inside"): what its mode packs, zeros in the
    members its mode does not use (a member no mode declared is rejected by pack_block)."""
    values = {name: np.zeros(size) for name, size in _LAYOUT if name.startswith(f"{region}_")}
    values.update(modes.pack_region(region, style, data_range))
    return values


def _mesh_only_uniforms(view, snapshot, mesh_layers):
    """A pass with no volume: an empty march that composites the meshes over the background."""
    values = {name: np.zeros(size) for name, size in _LAYOUT}
    x, y, _, _ = view.rect
    values.update(ndc_to_world=inverse(view.proj @ view.view), world_to_index=np.eye(4),
                  world_to_camera=np.eye(4), view_z_row=view.view[2], dims=[1.0, 1.0, 1.0, 1.0],
                  march=[1.0, 1.0, 0.0, 0.0], pixels=[x, y, view.full_size[0], view.full_size[1]],
                  cells=[1.0, 1.0, 1.0, 0.0], cell_edges=[8.0, 8.0, 8.0, 0.0], visible_lo=[1.0, 1.0, 1.0, 0.0], envelope=[1.0, 1.0, 1.0, 0.0],
                  meshes=[mesh_layers, 1.0, 0.0, 1.0], background=background_rgba(snapshot))
    return gpu_shaders.pack_block(_LAYOUT, values)


def background_rgba(snapshot):
    """The world colour, premultiplied: nothing with a transparent film."""
    return (0.0, 0.0, 0.0, 0.0) if snapshot.transparent else (*snapshot.background[:3], 1.0)


def march_defines(vol, baked):
    """The define set of the ray march variant a pass needs (vol None: a pass for the meshes alone).
    llvmpipe pays for code in the march loop even where no pixel runs it: compile in only what
    this volume needs."""
    if vol is None:
        return gpu_shaders.raymarch_defines()
    return cutter_defines(vol) | labels_deferred(vol, baked) | gpu_shaders.raymarch_defines(
                                        vol.march_styles[0].mode, vol.march_styles[1].mode, with_envelope=baked is not None,
                                        with_surface=baked is not None and vol.draw.envelope.opacity > 0.0,
                                        features=modes.features(vol.march_styles),
                                        with_labels=baked is None and vol.labels is not None,
                                        bricks=vol.bricks.count if vol.bricks is not None else 1,
                                        opacity_exponent=march_parameters(vol.index_to_world, vol.draw.sample_rate)[1],
                                        with_slices=bool(getattr(vol.draw, "slices", ())))


def traced_members(vol):
    """(range, color, majorant) of each region whose mode traces the ray, as the uniform block holds them."""
    data_range = (vol.entry.grid.value_min, vol.entry.grid.value_max)
    found = []
    for region, style in zip(("outside", "inside"), vol.march_styles):
        if modes.of_style(style).traces_ray:
            packed = modes.pack_region(region, style, data_range)
            found.append(tuple(np.asarray(packed[f"{region}_{name}"], np.float32).ravel()
                               for name in ("range", "color", "majorant")))
    return tuple(found)


def labels_deferred(vol, baked):
    """LABELS_OPAQUE where the inside style draws the labels in their colours, the labels are the inside
    region and exactly the opaque shown ones (volume_cache.labels_opaque_region), and the outside style
    stops a ray once it is opaque: a ray's first inside sample then ends it, and the labels mode picks and
    shades its surface once a ray, in its finish (gpu_shaders/modes/labels.glsl)."""
    exact = baked is None and vol.labels is not None and vol.label_colours is not None and \
        modes.of_style(vol.inside).draws_labels and modes.stops_on_opacity(vol.outside) and \
        volume_cache.labels_opaque_region(vol.labels, vol.label_colours)
    return {"LABELS_OPAQUE": ""} if exact else {}


def gradient_per_sample(vol, defines):
    """Whether a pass reads the gradient at every sample (a shading style, the 2D TF) of one texture
    (a bricked volume's brick edges would need a gradient texture a brick; it computes the gradient)."""
    return vol is not None and "BRICKS" not in defines and \
        ("WITH_SHADING" in defines or any(modes.of_style(s).lut2d for s in vol.march_styles))


def _depth_order(resolved, view):
    """Far to near by the view depth of each box centre."""
    def centre_depth(vol):
        centre = vol.index_to_world @ np.append((np.array(vol.entry.grid.shape) - 1) / 2.0, 1.0)
        return float(view.view[2] @ centre)     # view z is negative in front of the camera
    return sorted(resolved, key=centre_depth)


def envelope_field(vol):
    """The volume's baked envelope field (GPU), or None when it has no envelope."""
    env = vol.draw.envelope
    if env is None:
        return None
    key = (vol.entry.key, env.name)
    cached = env.rows_cache.get(key)
    if cached is None:
        # once per frame, not per band: the rows are also the diff key against the last bake
        grid = field.FieldGrid(vol.entry.grid.shape, vol.index_to_world, env.resolution)
        cached = env.rows_cache[key] = (grid, grid.element_rows(env.elements))
    grid, rows = cached
    return envelope_gpu.baked_field(key, vol.entry.grid.shape, grid, rows, vol.entry.cell_size,
                                    vol.entry.cells.shape[:3])


def _rect_batch(shader, rect, width, height):
    """Two triangles covering rect (x, y, w, h) of a width x height target: its edges lie on pixel
    edges, so it covers exactly the rect's pixel centres (and no GPU state, such as the scissor,
    is changed around Blender's own drawing)."""
    from gpu_extras.batch import batch_for_shader
    x, y, w, h = rect
    x0, x1 = 2.0 * x / width - 1.0, 2.0 * (x + w) / width - 1.0
    y0, y1 = 2.0 * y / height - 1.0, 2.0 * (y + h) / height - 1.0
    return batch_for_shader(shader, 'TRIS', {"pos": ((x0, y0), (x1, y0), (x1, y1), (x0, y0), (x1, y1), (x0, y1))})


_placeholders = {}
_lut_textures = {}


def release_textures():
    """Forget the placeholder and lookup-table textures (render_engine.release_gpu_resources)."""
    _placeholders.clear()
    _lut_textures.clear()
    world_texture.release()


def _tf2d_texture(outside, inside):
    """The pass's 2D transfer function texture (TF2D_SIZE x 2 TF2D_SIZE: the outside style's, then the
    inside's), cached by content."""
    import gpu
    table = modes.tf2d_rows(outside, inside)
    key = ("tf2d", table.tobytes())
    tex = _lut_textures.get(key)
    if tex is None:
        if len(_lut_textures) >= 16:
            _lut_textures.clear()
        data = gpu.types.Buffer('FLOAT', table.size, table.ravel())
        tex = _lut_textures[key] = gpu.types.GPUTexture((table.shape[1], table.shape[0]), format='RGBA32F', data=data)
    return tex


def _lut_texture(outside, inside):
    """The pass's colour ramp texture (LUT_SIZE x 2: the outside style's row, the inside's), cached by
    content: a ramp is baked and uploaded once while it does not change."""
    import gpu
    table = modes.lut_rows(outside, inside)
    key = table.tobytes()
    tex = _lut_textures.get(key)
    if tex is None:
        if len(_lut_textures) >= 16:
            _lut_textures.clear()
        size = table.shape[1], table.shape[0]
        tex = _lut_textures[key] = gpu.types.GPUTexture(
            size, format='RGBA32F', data=gpu.types.Buffer('FLOAT', table.size, table.ravel()))
    return tex


def _placeholder(fmt, value, size=(1, 1, 1)):
    """A one-texel texture bound where an input is absent (samplers must be bound): 3D where a
    volume has no envelope, 2D (size (1, 1)) where there are no meshes or fewer layers; the
    uniforms say which inputs are valid, so the march never reads it."""
    import gpu
    key = (size, fmt, value)
    tex = _placeholders.get(key)
    if tex is None:
        tex = _placeholders[key] = gpu.types.GPUTexture(size, format=fmt)
        tex.clear(format='FLOAT', value=value)
    return tex


class FrameRenderer:
    """Draws frames; between frames it keeps only its two pairs of render targets (reused while the
    size stays), the accumulation targets of its running means, the mesh layers of the last rect
    drawn, and the module caches."""

    def __init__(self):
        self._targets = {}          # (width, height) -> two (RGBA32F colour, R32F depth) pairs
        self._denoise_targets = {}  # (width, height) -> two (RGBA32F albedo, RGBA32F normal) pairs
        self._resolved = None       # (weak reference to a snapshot, [its resolved volumes, their boxes])
        self._accumulations = {}    # (slot, width, height) -> [two RGBA32F means, R32F depth, count, current]
        self._layers = None         # (key, meshes, MeshLayers): the last rect's rasterised meshes

    def release(self):
        """Let go of every GPU object this renderer holds (render_engine.release_gpu_resources)."""
        self._targets.clear()
        self._denoise_targets.clear()
        self._accumulations.clear()
        self._layers = None
        self._resolved = None

    def _resolve(self, snapshot, report_error):
        """resolve(), the uploads and the visible boxes once per snapshot: the bands and samples of a frame
        share its snapshot (a new frame takes a new one). Kept only while the snapshot lives, so
        that no volume outlives its frame here (the cache may free it, or load another in its
        place)."""
        import weakref
        if self._resolved is not None and self._resolved[0]() is snapshot and self._resolved[1]:
            return self._resolved[1][0]
        self._resolved = None
        resolved, textures = [], {}
        for vol in resolve(snapshot, report_error):
            if self._upload(vol, snapshot.texture_format, textures, report_error):
                resolved.append(vol)
        boxes = {id(vol): visible_box(vol.entry, np.array(vol.entry.grid.shape, float), vol.march_styles,
                                      label_cells(vol))
                 for vol in resolved}
        held = [(resolved, boxes, textures)]
        weakref.finalize(snapshot, held.clear)
        self._resolved = (weakref.ref(snapshot), held)
        return held[0]

    @staticmethod
    def _upload(vol, texture_format, textures, report_error):
        """The volume's textures into textures[id(vol)] (its bricks; its labels' mask, without which
        it is drawn without the labels' region); False, after reporting, when the GPU refuses them."""
        try:
            textures[id(vol)] = volume_bricks.textures(vol.entry, texture_format, vol.bricks)
        except volume_bricks.BrickUploadError as exc:
            report_error(vol.draw.name, str(exc))
            return False
        if vol.labels is not None:
            try:
                volume_cache.label_textures(vol.labels)
            except Exception:      # the gpu module raises a bare Exception; MemoryError staging it
                report_error(vol.draw.name, "the GPU could not take the labels' mask "
                             f"({' x '.join(map(str, vol.labels.mask.shape))} voxels): drawn without them")
                vol.labels = None
        return True

    def _targets_of(self, width, height):
        """This renderer's ping-pong targets of the size: what draw returns is valid until its next call."""
        import gpu
        key = (width, height)
        targets = self._targets.get(key)
        if targets is None:
            if len(self._targets) >= 2:     # a final render's two band heights; the viewport's one size
                self._targets.clear()       # (GPU memory: 40 MB a pair at 1920x1080)
            targets = self._targets[key] = [(gpu.types.GPUTexture(key, format='RGBA32F'),
                                             gpu.types.GPUTexture(key, format='R32F')) for _ in range(2)]
        return targets

    def _denoise_targets_of(self, width, height):
        """The ping-pong (albedo, normal) targets of a draw with the denoising data, as _targets_of."""
        import gpu
        key = (width, height)
        targets = self._denoise_targets.get(key)
        if targets is None:
            if len(self._denoise_targets) >= 2:
                self._denoise_targets.clear()
            targets = self._denoise_targets[key] = [tuple(gpu.types.GPUTexture(key, format='RGBA32F')
                                                          for _ in range(2)) for _ in range(2)]
        return targets

    def draw(self, snapshot, view, report_error, denoise_data=False):
        """Render view.rect; returns (color, depth) GPU textures of the rect's size, valid until the
        next draw of this renderer; with denoise_data (color, depth, albedo, normal): the march
        variant that writes the denoising data too (engine/passes.py)."""
        import gpu

        resolved, boxes, volume_textures = self._resolve(snapshot, report_error)
        world = getattr(snapshot, "world_texture", None)
        volume_cache.retain({vol.entry.key for vol in resolved}
                            | {volume_cache.cache_key(d.path, d.grid_name) for d in snapshot.volumes})
        envelope_gpu.retain({(vol.entry.key, vol.draw.envelope.name) for vol in resolved if vol.draw.envelope})
        illumination.retain({(vol.entry.key, vol.draw.name) for vol in resolved})
        _, _, width, height = view.rect
        targets = self._targets_of(width, height)
        if denoise_data:        # each pair gains its albedo and normal, which start as nothing
            targets = [pair + extra for pair, extra in zip(targets, self._denoise_targets_of(width, height))]
            for extra in targets[0][2:]:
                extra.clear(format='FLOAT', value=(0.0, 0.0, 0.0, 0.0))
        # the world colour goes under everything on the last pass (over_behind), where the opaque
        # meshes can hide it; the passes start from transparent
        targets[0][0].clear(format='FLOAT', value=(0.0, 0.0, 0.0, 0.0))
        # the shader's far depth: it is compiled with constants' value at the time (a test changes it)
        targets[0][1].clear(format='FLOAT', value=(constants.FAR_DEPTH,))
        is_ortho = abs(view.proj[3, 3] - 1.0) < 1e-9
        layers = self._mesh_layers(snapshot.meshes, view, is_ortho)
        if not resolved and layers is None:
            for texture in targets[0][::2]:     # the colour, and the albedo the world colour is
                texture.clear(format='FLOAT', value=background_rgba(snapshot))
            return targets[0]
        mesh_textures = self._mesh_samplers(layers, width, height)
        strokes = screen_stroke_count(snapshot, view)
        scene_defines = gpu_shaders.raymarch_defines(with_screen=strokes > 0, with_meshes=layers is not None,
                                                     with_denoise_data=denoise_data)

        batch = None
        ordered = _depth_order(resolved, view) or [None]      # None: a pass for the meshes alone
        src = 0
        for number, vol in enumerate(ordered):
            last_pass = number == len(ordered) - 1
            baked = envelope_field(vol) if vol is not None else None
            defines = {**scene_defines, **march_defines(vol, baked)}
            defines.update(cut_normal_defines(vol, defines))     # consistent clipping next to the cuts
            if "WITH_SCENE_LIGHTS" in defines:
                defines["SCENE_LIGHT_COUNT"] = str(mode_shading.light_count(getattr(snapshot, "lights", ())))
            if gradient_per_sample(vol, defines) and \
                    volume_cache.gradient_texture(vol.entry, snapshot.texture_format) is not None:
                defines["WITH_GRADIENT_TEXTURE"] = ""     # one fetch a shaded sample, not six
            if "WITH_LABELS" in defines and "BRICKS" not in defines and \
                    volume_cache.label_mask_texture(vol.labels) is not None:
                defines["LABEL_FILTERED"] = ""      # the labels' mask filtered by the texture unit (2 B a voxel:
                #                                     not for a volume large enough to be bricked)
            traced = vol is not None and any(modes.of_style(s).traces_ray for s in vol.march_styles)
            if world is not None and traced:
                defines["WITH_WORLD_TEXTURE"] = ""      # the World's environment lights the path tracer
            if traced:
                vol.mesh_medium = illumination.traced_mesh_medium(vol, snapshot.meshes)
                if vol.mesh_medium is not None:
                    defines["WITH_MESH_MEDIUM"] = ""    # the meshes block the paths' rays
            shader = gpu_shaders.get("mida_raymarch", defines)
            if batch is None:       # every variant reads the same vertex input
                batch = _fullscreen_batch(shader)
            box = None
            if vol is not None:
                brick_textures = volume_textures[id(vol)]
                cells = volume_cache.cells_texture(vol.entry, visible_intervals(vol.march_styles),
                                                   label_cells(vol))
                box = boxes[id(vol)]
            else:
                cells = _placeholder('RG32F', (0.0, 0.0))
                brick_textures = [cells]
            lut = _lut_texture(vol.outside, vol.inside) if vol is not None else \
                _placeholder('RGBA32F', (0.0, 0.0, 0.0, 0.0), (LUT_SIZE, 2))
            uses_tf2d = vol is not None and any(modes.of_style(s).lut2d for s in (vol.outside, vol.inside))
            tf2d = _tf2d_texture(vol.outside, vol.inside) if uses_tf2d else \
                _placeholder('RGBA32F', (0.0, 0.0, 0.0, 0.0), (1, 1))
            field_tex = baked.texture if baked else _placeholder('R32F', (0.0,))
            if "WITH_ILLUMINATION" in defines:      # shadows, occlusion: rebuilt only when their inputs change
                illumination.volume_texture(vol, baked, brick_textures, snapshot, volume_cache.label_textures(
                    vol.labels) if "WITH_LABELS" in defines else None)
            field_cells = baked.cells if baked else _placeholder('RG32F', (0.0, 0.0))
            values = pack_uniforms(vol, view, snapshot, last_pass=last_pass,
                                   field_shape=baked.grid.shape if baked else None,
                                   mesh_layers=layers.count if layers else 0, has_meshes=layers is not None,
                                   box=box)
            dst = 1 - src
            rect = self._pass_rect(vol, box, view, defines)
            if rect == (0, 0, width, height):
                rect = None
            # outside the rect no ray meets what the pass draws: its pixels get what the march would
            # write there, from a clear where nothing lies behind them (the first pass, no meshes, no
            # 2D envelope), else from the variant without the march, drawn under the marched rect
            cleared = rect is not None and number == 0 and not {"WITH_MESHES", "WITH_SCREEN"} & set(defines)
            if cleared:
                targets[dst][0].clear(format='FLOAT', value=background_rgba(snapshot) if last_pass
                                      else (0.0, 0.0, 0.0, 0.0))
                targets[dst][1].clear(format='FLOAT', value=(constants.FAR_DEPTH,))
                if denoise_data:
                    targets[dst][2].clear(format='FLOAT', value=background_rgba(snapshot) if last_pass
                                          else (0.0, 0.0, 0.0, 0.0))
                    targets[dst][3].clear(format='FLOAT', value=(0.0, 0.0, 0.0, 0.0))
            marches = rect is None or (rect[2] > 0 and rect[3] > 0)
            if cleared and not marches:
                src = dst
                continue
            ubo = gpu.types.GPUUniformBuf(gpu.types.Buffer('FLOAT', values.size, values))
            framebuffer = gpu.types.GPUFrameBuffer(color_slots=targets[dst])
            inputs = (ubo, brick_textures, cells, defines, vol, field_tex, field_cells, lut, tf2d, targets[src],
                      mesh_textures, world)
            with framebuffer.bind():
                gpu.state.viewport_set(0, 0, width, height)
                gpu.state.blend_set('NONE')
                gpu.state.depth_test_set('NONE')
                if rect is not None and not cleared:
                    composite_only = gpu_shaders.get("mida_raymarch", {**defines, "NO_MARCH": ""})
                    self._bind_inputs(composite_only, *inputs)
                    batch.draw(composite_only)
                if marches:
                    self._bind_inputs(shader, *inputs)
                    (batch if rect is None else _rect_batch(shader, rect, width, height)).draw(shader)
            src = dst
        return targets[src]

    def _mesh_layers(self, mesh_draws, view, is_ortho):
        """meshes.rasterize of the rect, remembered for the next draw of the same meshes and rect: the
        jittered samples of a band differ only in the ray march's seed (FrameView.sample), and a pass
        variant's holdouts are the same triangles. The key names the meshes' arrays by id, which
        the entry keeps alive, so no other array can take an id while it is remembered."""
        if not mesh_draws:
            return None
        key = (tuple((id(m.positions), id(m.normals), m.color, m.opaque, m.holdout) for m in mesh_draws),
               view.view.tobytes(), view.proj.tobytes(), tuple(view.full_size), tuple(view.rect), is_ortho)
        if self._layers is None or self._layers[0] != key:
            self._layers = None      # the old layers' textures go before the new ones are made
            layers = meshes.rasterize(mesh_draws, view.view, view.proj, is_ortho, view.full_size, view.rect)
            self._layers = (key, list(mesh_draws), layers)
        return self._layers[2]

    def accumulate(self, snapshot, view, report_error, samples, should_stop=None, slot="frame",
                   denoise_data=False):
        """Draw view.rect's jittered samples 0 .. samples - 1 (the seeds FrameView.sample gives) and
        average them on the GPU into the accumulation targets of slot (one a pass variant: each
        keeps its own); returns (mean colour, first sample's depth) textures, valid until the next
        accumulate of the slot at this size, and the samples averaged. should_stop() (a cancelled
        render) ends it between samples, after the first. denoise_data: the same draws write the
        denoising data, averaged alike (denoising_means)."""
        from dataclasses import replace
        count = 0
        extra = {"denoise_data": True} if denoise_data else {}      # else the plain call
        for index in range(max(1, int(samples))):
            if index and should_stop is not None and should_stop():
                break
            drawn = self.draw(snapshot, replace(view, sample=index), report_error, **extra)
            count = self.add_sample(slot, drawn[0], drawn[1], index)
            for which, texture in zip(("albedo", "normal"), drawn[2:]):
                self.add_sample((slot, which), texture, drawn[1], index)
        return self.mean_of(slot, view.rect[2], view.rect[3]) + (count,)

    def denoising_means(self, slot, width, height):
        """(albedo, normal) textures of the mean an accumulate of slot with denoise_data left."""
        return tuple(self.mean_of((slot, which), width, height)[0] for which in ("albedo", "normal"))

    def add_sample(self, slot, color, depth, index):
        """Fold a drawn sample's (colour, depth) textures into slot's running mean as its sample
        number index + 1 (index 0 starts the mean again and keeps its depth); returns the count."""
        import gpu
        width, height = color.width, color.height
        means = self._accumulation_of(slot, width, height)
        if index == 0:
            shader = gpu_shaders.get("accumulate_first")
            out, slots = 0, (means[0], means[2])
        else:
            shader = gpu_shaders.get("accumulate")
            out, slots = 1 - means[4], (means[1 - means[4]],)
        framebuffer = gpu.types.GPUFrameBuffer(color_slots=slots)
        with framebuffer.bind():
            gpu.state.viewport_set(0, 0, width, height)
            gpu.state.blend_set('NONE')
            gpu.state.depth_test_set('NONE')
            shader.bind()
            shader.uniform_sampler("sample_color", color)
            if index == 0:
                shader.uniform_sampler("sample_depth", depth)
            else:
                shader.uniform_sampler("prev_mean", means[means[4]])
                shader.uniform_float("count", float(index + 1))
            _fullscreen_batch(shader).draw(shader)
        means[3], means[4] = index + 1, out
        return index + 1

    def mean_of(self, slot, width, height):
        """(mean colour, first depth) textures of slot's running mean at this size."""
        means = self._accumulation_of(slot, width, height)
        return means[means[4]], means[2]

    def _accumulation_of(self, slot, width, height):
        import gpu
        key = (slot, width, height)
        means = self._accumulations.get(key)
        if means is None:
            sizes = {k[1:] for k in self._accumulations}
            if len(sizes | {(width, height)}) > 2:     # as _targets_of: two band heights, or one viewport
                self._accumulations.clear()
            size = (width, height)
            means = self._accumulations[key] = [gpu.types.GPUTexture(size, format='RGBA32F'),
                                                gpu.types.GPUTexture(size, format='RGBA32F'),
                                                gpu.types.GPUTexture(size, format='R32F'), 0, 0]
        return means

    @staticmethod
    def _bind_inputs(shader, ubo, brick_textures, cells, defines, vol, field_tex, field_cells, lut, tf2d,
                     previous, mesh_textures, world):
        """Bind a march variant and its inputs (previous: the targets of the passes behind; world: the
        snapshot's World texture, bound where the variant traces with it)."""
        shader.bind()
        shader.uniform_block("frame", ubo)
        shader.uniform_sampler("volume_tex", brick_textures[0])
        for number_in_plan, brick in enumerate(brick_textures[1:], 1):
            shader.uniform_sampler(f"brick{number_in_plan}_tex", brick)
        shader.uniform_sampler("cells_tex", cells)
        if "WITH_LABELS" in defines:
            label_tex, label_cells = volume_cache.label_textures(vol.labels)
            if "LABEL_FILTERED" in defines:
                label_tex = volume_cache.label_mask_texture(vol.labels)
            shader.uniform_sampler("label_tex", label_tex)
            shader.uniform_sampler("label_cells_tex", label_cells)
        else:
            shader.uniform_sampler("field_tex", field_tex)
            shader.uniform_sampler("field_cells_tex", field_cells)
        shader.uniform_sampler("lut_tex", lut)
        shader.uniform_sampler("tf2d_tex", tf2d)
        if "WITH_LABEL_COLOURS" in defines:     # the label map and its colours (modes/labels.py)
            numbers, colours = (volume_cache.label_colour_textures(vol.label_colours) if vol.label_colours else
                                (_placeholder('R32F', (0.0,)), _placeholder('RGBA32F', (0.0,) * 4, (1, 1))))
            shader.uniform_sampler("label_numbers_tex", numbers)
            shader.uniform_sampler("label_colours_tex", colours)
            shader.uniform_sampler("label_uniform_tex", volume_cache.label_uniform_texture(vol.label_colours)
                                   if vol.label_colours else _placeholder('R32F', (-1.0,)))
        if "WITH_CELL_MAJORANTS" in defines:   # the path tracer's (modes/cinematic.py cell_majorants)
            meshes = vol.mesh_medium if "WITH_MESH_MEDIUM" in defines else None
            shader.uniform_sampler("majorant_cells_tex", volume_cache.majorant_texture(
                vol.entry, traced_members(vol),
                (meshes.key, illumination.mesh_cell_maxima(meshes, vol.entry)) if meshes is not None else None))
            if meshes is not None:
                shader.uniform_sampler("meshes_tex", illumination.mesh_medium_texture(meshes))
        if "WITH_ILLUMINATION" in defines:
            shader.uniform_sampler("illum_tex", illumination.texture_of(vol))
        if "WITH_GRADIENT_TEXTURE" in defines:
            shader.uniform_sampler("gradient_tex", volume_cache.cached_gradient(vol.entry))
        if "WITH_WORLD_TEXTURE" in defines:
            shader.uniform_sampler("world_tex", world_texture.texture_of(world))
        shader.uniform_sampler("prev_color", previous[0])
        shader.uniform_sampler("prev_depth", previous[1])
        if len(previous) > 2:     # WITH_DENOISE_DATA
            shader.uniform_sampler("prev_albedo", previous[2])
            shader.uniform_sampler("prev_normal", previous[3])
        for name, tex in mesh_textures:
            shader.uniform_sampler(name, tex)

    @staticmethod
    def _pass_rect(vol, box, view, defines):
        """The rect (in the band's pixels) whose rays can meet what a pass draws, or None for all of
        it: the visible box's and the caps' (cap_box), or the whole volume's where the envelope's surface
        (its crossings are searched along the whole ray) or a slice is drawn."""
        if vol is None:
            return None
        dims = np.array(vol.entry.grid.shape, float)
        if "WITH_SURFACE" in defines or "WITH_SLICES" in defines:     # anywhere in the box
            box = ([-0.5, -0.5, -0.5], dims - 0.5)
        for cutter in getattr(vol.draw, "cutters", ())[:constants.MAX_CUTTERS]:
            if cutter.caps:
                box = _union_box(box, cap_box(vol, dims, cutter))
        return march_rect(vol.index_to_world, box[0], box[1], view)

    @staticmethod
    def _mesh_samplers(layers, width, height):
        """(sampler name, texture) for the mesh inputs of the march; empty ones without meshes."""
        if layers is None:
            color = _placeholder('RGBA32F', (0.0, 0.0, 0.0, 0.0), (1, 1))
            depth = _placeholder('R32F', (1.0,), (1, 1))
            colors, depths, opaque = [], [], (color, depth)
        else:
            colors, depths, opaque = layers.layer_colors, layers.layer_depths, (layers.opaque_color,
                                                                                 layers.opaque_depth)
        out = [("opaque_color", opaque[0]), ("opaque_depth", opaque[1])]
        for i in range(PEEL_LAYERS):
            out.append((f"layer_color{i}", colors[i] if i < len(colors) else
                        _placeholder('RGBA32F', (0.0, 0.0, 0.0, 0.0), (1, 1))))
            out.append((f"layer_depth{i}", depths[i] if i < len(depths) else _placeholder('R32F', (1.0,), (1, 1))))
        return out



def _fullscreen_batch(shader):
    """One triangle over the viewport, for the shaders that read only the vertex input pos."""
    from gpu_extras.batch import batch_for_shader
    return batch_for_shader(shader, 'TRIS', {"pos": ((-1.0, -1.0), (3.0, -1.0), (-1.0, 3.0))})


def wait_for_gpu(texture):
    """Return once the GPU has written texture: one texel read back (a whole texture's read-back
    would cost the viewport's frame what the accumulation on the GPU saved)."""
    import gpu
    framebuffer = gpu.types.GPUFrameBuffer(color_slots=(texture,))
    with framebuffer.bind():
        framebuffer.read_color(0, 0, 1, 1, 4, 0, 'FLOAT')


def read_texture(texture, channels):
    """Copy a float texture to numpy, shape (height, width, channels), row 0 at the bottom."""
    # gpu.types.Buffer exposes multi-dimensional data with Fortran strides
    # over C-ordered memory; the transpose is the memory order.
    memory = np.asarray(texture.read(), dtype=np.float32).T.reshape(-1)
    return memory.reshape(texture.height, texture.width, -1)[..., :channels]
