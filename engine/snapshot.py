"""What a frame needs, read once from the evaluated depsgraph into plain data.

Reading animated properties from the evaluated datablocks is what makes
every style keyframable: the depsgraph has already evaluated the F-curves
for the frame being drawn.
"""

from dataclasses import dataclass, field

import bpy
import numpy as np

from ..envelope import field as metaball_field
from ..reference.style import Light
from . import envelope_data, meshes, preview, volume_cache, world_texture


@dataclass
class VolumeDraw:
    name: str             # original object name, for messages
    path: str             # absolute path of the .vdb file
    grid_name: str
    object_matrix: np.ndarray
    sample_rate: float
    outside: object       # RegionStyle
    inside: object        # RegionStyle
    ranges_initialized: bool
    envelope: object = None            # Envelope or None
    labels: tuple = ()                 # absolute paths of the shown labels where they are the inside region
    cutters: tuple = ()                # reference.cutters.Cutter of the volume object's enabled cutters
    label_table: tuple = ()            # segmentation.label_map.LabelEntry of every label, for their colours
    slices: tuple = ()                 # SliceDraw of the volume's shown slice planes
    consistent_normals: bool = True    # the envelopes' surfaces shade the samples next to them (cut_normals.glsl)


@dataclass
class SliceDraw:
    """A slice plane as the frame draws it (volume/slicing.py: its plane frame, world)."""
    name: str                           # the slice object's name
    frame: np.ndarray                   # plane frame F: half axes U, V, unit normal N, centre C
    source: str                         # 'GREY' (the window), 'OUTSIDE' or 'INSIDE' (that style's ramp)
    low: float                          # the greyscale window
    high: float
    nearest: bool
    opacity: float
    cut: bool


@dataclass
class Envelope:
    name: str                           # the envelope object's name (cache key part)
    elements: object                    # envelope.field.Elements, world space: painted, then the preview
    threshold: float
    resolution: int
    color: tuple
    opacity: float
    rows_cache: dict = field(default_factory=dict)   # per frame: field grid and element rows (bands share it)


@dataclass
class ScreenEnvelope:
    strokes: np.ndarray                 # (n, 4): u, v, radius, signed strength
    threshold: float
    show_edges: bool
    color: tuple
    opacity: float


@dataclass
class Snapshot:
    volumes: list = field(default_factory=list)
    background: tuple = (0.0, 0.0, 0.0)
    transparent: bool = False
    use_jitter: bool = True
    texture_format: str = 'R32F'
    frame: int = 0
    screen: object = None               # ScreenEnvelope or None
    meshes: list = field(default_factory=list)   # meshes.MeshDraw of the scene's visible meshes
    frame_aspect: float = 1.0           # camera frame width / height
    lights: list = field(default_factory=list)   # reference.style.Light of the scene's visible lights
    world_texture: object = None        # world_texture.WorldTexture where the World lights by an image, else None


def envelope_of(settings, volume_name, depsgraph, final_render=False, volume_obj=None):
    """The envelope of the volume object named volume_name (or volume_obj), read from the evaluated
    MetaBall (and its family); None without one."""
    if volume_obj is None:
        volume_obj = bpy.data.objects.get(volume_name)
    env = envelope_data.envelope_of(volume_obj) if volume_obj is not None else None
    element_preview = preview.element_for(volume_name, final_render)
    if env is None and element_preview is None:
        return None
    elements, threshold, name = metaball_field.Elements.empty(), metaball_field.DEFAULT_THRESHOLD, ""
    metas = [o for o in depsgraph.objects if o.type == 'META']
    # an envelope outside the view layer (hidden, excluded) is empty
    obj = next((o for o in metas if o.original == env), None) if env is not None else None
    if obj is not None:
        elements = envelope_data.family_elements(obj, metas)
        threshold = max(float(obj.data.threshold), 1e-6)
        name = obj.original.name
    if element_preview is not None:
        # last, so that moving the brush only replaces the last element of the bake
        elements = metaball_field.concatenate([elements, element_preview])
    return Envelope(name, elements, threshold, settings.envelope_resolution,
                    tuple(settings.envelope_color), settings.envelope_opacity)


def screen_envelope(scene, final_render=False):
    settings = scene.mida
    strokes = [(*s.location, s.radius, -s.strength if s.use_negative else s.strength)
               for s in settings.screen_strokes if s.radius > 0]
    circle = preview.circle(final_render)
    if circle is not None:
        strokes.append((*circle.location, circle.radius, -circle.strength if circle.negative else circle.strength))
    if not strokes:
        return None
    return ScreenEnvelope(np.array(strokes, np.float64), settings.screen_threshold, settings.show_envelope_edges,
                          tuple(settings.screen_color), settings.screen_opacity)


RANGE_PATHS = {f"mida.{region}.{bound}" for region in ("outside", "inside") for bound in ("range_low", "range_high")}


def ranges_chosen(volume):
    """True once the visible ranges were chosen (edited, set from the histogram) or are animated:
    F-curves and drivers write them without the update that marks an edit."""
    volume = volume.original
    if volume.mida.ranges_initialized:
        return True
    anim = volume.animation_data
    if anim is None:
        return False
    from bpy_extras import anim_utils
    paths = {d.data_path for d in anim.drivers}
    channels = anim_utils.animdata_get_channelbag_for_assigned_slot(anim)
    if channels is not None:
        paths.update(fc.data_path for fc in channels.fcurves)
    return not paths.isdisjoint(RANGE_PATHS)


def frame_filepath(volume, scene_frame):
    """Absolute path of the file a Volume reads at scene_frame: for a numbered sequence
    (is_sequence) the frame's file, picked as Blender picks it (frame_start, frame_duration,
    frame_offset, sequence_mode); None where a Clip sequence shows nothing. Computed from the
    settings rather than read from volume.grids, which is empty until Blender loads the grids
    (and background renders keep Blender from loading its own copy)."""
    path = bpy.path.abspath(volume.filepath, library=volume.library)
    if not volume.is_sequence:
        return path
    number = volume_cache.sequence_frame(scene_frame, volume.frame_start, volume.frame_duration,
                                         volume.frame_offset, volume.sequence_mode)
    return None if number is None else volume_cache.sequence_path(path, number)


def volume_file(volume, scene_frame=None):
    """Absolute path of the file a (possibly evaluated) Volume datablock reads at scene_frame (default:
    the context scene's frame); a sequence outside its Clip range gives its first file's path."""
    if scene_frame is None:
        scene_frame = bpy.context.scene.frame_current
    path = frame_filepath(volume, scene_frame)
    return bpy.path.abspath(volume.filepath, library=volume.library) if path is None else path


def shown_labels(volume):
    """Absolute paths of a (possibly evaluated) Volume's labels marked as shown, each carrying the
    label's number in its file (label_io.LabelFile: 0 a mask file, 1..255 a label of a label map)."""
    from ..segmentation.label_io import LabelFile
    return tuple(LabelFile(bpy.path.abspath(label.filepath, library=volume.library), label.map_value)
                 for label in volume.mida.labels if label.show and label.filepath)


def label_entries(volume):
    """The (possibly evaluated) Volume's labels as a label map draws them in their colours (modes/labels.py):
    segmentation.label_map.LabelEntry of each label with a file, in list order (a map's number in it)."""
    from ..segmentation.label_io import LabelFile
    from ..segmentation.label_map import LabelEntry
    return tuple(LabelEntry(LabelFile(bpy.path.abspath(label.filepath, library=volume.library), label.map_value),
                            tuple(label.color), float(label.opacity), bool(label.show))
                 for label in volume.mida.labels if label.filepath)


def take(depsgraph, space_view3d=None):
    """Snapshot of the depsgraph; space_view3d restricts to what that viewport shows."""
    scene = depsgraph.scene
    snap = Snapshot()
    world = scene.world
    snap.background = tuple(world.color) if world is not None else (0.0, 0.0, 0.0)
    snap.world_texture = world_texture.of_world(world)
    snap.transparent = scene.render.film_transparent
    snap.use_jitter = scene.mida.use_jitter
    snap.texture_format = scene.mida.texture_format
    snap.frame = scene.frame_current
    final_render = space_view3d is None
    snap.screen = screen_envelope(scene, final_render)
    snap.meshes = meshes.collect(depsgraph, space_view3d)
    render = scene.render
    snap.frame_aspect = (render.resolution_x * render.pixel_aspect_x) / max(render.resolution_y * render.pixel_aspect_y, 1e-9)
    for inst in depsgraph.object_instances:
        obj = inst.object
        if obj.type == 'LIGHT':
            light = scene_light(obj, inst.matrix_world, space_view3d)
            if light is not None:
                snap.lights.append(light)
            continue
        if obj.type != 'VOLUME':
            continue
        if space_view3d is not None and not obj.original.visible_get(viewport=space_view3d):
            continue
        volume = obj.data
        settings = volume.mida
        path = frame_filepath(volume, scene.frame_current)
        if path is None:        # a Clip sequence outside its frames: nothing to draw, as in Blender
            continue
        use_labels = settings.region_source == 'LABELS'     # the labels, not the envelope, are inside
        snap.volumes.append(VolumeDraw(
            name=obj.original.name,
            path=path,
            grid_name=settings.grid_name,
            object_matrix=np.array(inst.matrix_world, dtype=np.float64),
            sample_rate=settings.sample_rate,
            outside=settings.outside.to_style(),
            inside=settings.inside.to_style(),
            ranges_initialized=ranges_chosen(volume),
            envelope=None if use_labels else envelope_of(settings, obj.original.name, depsgraph, final_render,
                                                         obj.original),
            labels=shown_labels(volume) if use_labels else (),
            cutters=volume_cutters(obj, depsgraph),
            label_table=label_entries(volume),
            slices=volume_slices(settings, depsgraph, space_view3d),
            consistent_normals=settings.envelope_consistent_normals,
        ))
    # a slice's plane mesh places the slice; it is not drawn as a mesh
    placing = slice_objects()
    snap.meshes = [m for m in snap.meshes if m.name not in placing]
    return snap


def slice_objects():
    """Names of the objects that place some volume's slices."""
    return {s.object.name for volume in bpy.data.volumes for s in volume.mida.slices if s.object is not None}


def slice_frame(obj):
    """The plane frame (volume/slicing.py) of a slice's object as it stands: an Empty's square of its
    display size, a mesh's box in its own x and y; None where it has no area."""
    from ..volume import slicing
    if obj.type == 'EMPTY':
        centre, half = (0.0, 0.0, 0.0), (obj.empty_display_size,) * 2
    else:
        centre, half = slicing.rectangle_of_points([tuple(c) for c in obj.bound_box])
    try:
        return slicing.plane_frame(np.array(obj.matrix_world, np.float64), centre, half)
    except slicing.SliceError:
        return None


def volume_slices(settings, depsgraph, space_view3d=None):
    """The shown slices of a volume's (evaluated) settings whose object the frame shows, placed by the
    object's evaluated transform (keyframes, parents and constraints move them), in list order; an
    object scaled to nothing shows none."""
    found = []
    for entry in settings.slices:
        target = entry.object
        if not entry.show or target is None:
            continue
        original = target.original
        if original.hide_render if space_view3d is None else not original.visible_get(viewport=space_view3d):
            continue
        frame = slice_frame(original.evaluated_get(depsgraph))
        if frame is None:
            continue
        half_window = 0.5 * entry.window
        found.append(SliceDraw(original.name, frame, entry.source, entry.level - half_window,
                               entry.level + half_window, entry.interpolation == 'NEAREST', entry.opacity,
                               entry.cut))
    return tuple(found)


def volume_cutters(obj, depsgraph):
    """The cutters of an evaluated volume object (obj.mida_cut): each enabled entry with an object,
    fitted to that object's evaluated transform (keyframes, drivers, parents and constraints move the
    cut), in list order; an object scaled to nothing cuts nothing."""
    from ..reference import cutters
    found = []
    for entry in obj.mida_cut.cutters:
        target = entry.object
        if not entry.enabled or target is None:
            continue
        target = target.original.evaluated_get(depsgraph)
        shape = entry.shape
        if target.type == 'EMPTY':
            if shape == 'AUTO':
                shape = cutters.shape_of('EMPTY', target.empty_display_type, None)
            fit = cutters.fit_empty(target.empty_display_size)
        else:
            corners = np.array([tuple(c) for c in target.bound_box], np.float64)
            lo, hi = corners.min(axis=0), corners.max(axis=0)
            if shape == 'AUTO':
                shape = cutters.shape_of(target.type, None, hi - lo)
            fit = cutters.fit_box(shape, lo, hi)
        world_to_unit = cutters.world_to_unit(np.array(target.matrix_world, np.float64), fit)
        if world_to_unit is None:
            continue
        half = 0.5 * entry.cap_window
        found.append(cutters.Cutter(shape, world_to_unit, entry.invert, entry.action, entry.combine,
                                    entry.cap if entry.action == 'HIDE' else 'NONE', entry.cap_level - half,
                                    entry.cap_level + half, target.name, cut_normal=entry.use_cut_normal))
    return tuple(found)


def scene_light(obj, matrix_world, space_view3d=None):
    """A light object as the shading sees it (evaluated: keyframed lights animate), or None where it
    is hidden or gives no light. Area lights are points from their centre to the shading modes; their
    half axes (area_u, area_v: the object's scale included) let the path tracer sample their surface."""
    if space_view3d is not None and not obj.original.visible_get(viewport=space_view3d):
        return None
    data = obj.data
    if data.energy <= 0.0:
        return None
    matrix = np.array(matrix_world, dtype=np.float64)
    axis = -matrix[:3, 2]
    direction = axis / max(np.linalg.norm(axis), 1e-30)
    kind = data.type if data.type in ('SUN', 'SPOT') else 'POINT'
    area = {}
    if data.type == 'AREA':
        wide = data.shape in ('RECTANGLE', 'ELLIPSE')
        area = dict(area_u=tuple(matrix[:3, 0] * 0.5 * data.size),
                    area_v=tuple(matrix[:3, 1] * 0.5 * (data.size_y if wide else data.size)),
                    area_disk=data.shape in ('DISK', 'ELLIPSE'))
    return Light(kind, tuple(matrix[:3, 3]), tuple(direction), tuple(data.color), float(data.energy),
                 float(getattr(data, "spot_size", 0.0)), float(getattr(data, "spot_blend", 0.0)),
                 float(data.angle if kind == 'SUN' else getattr(data, "shadow_soft_size", 0.0)), **area)


def camera_matrices(depsgraph, camera, width, height):
    """View and projection matrices of a camera object for a width x height frame."""
    scene = depsgraph.scene
    cam_eval = camera.evaluated_get(depsgraph)
    proj = cam_eval.calc_matrix_camera(depsgraph, x=width, y=height,
                                       scale_x=scene.render.pixel_aspect_x,
                                       scale_y=scene.render.pixel_aspect_y)
    view = cam_eval.matrix_world.inverted()
    return np.array(view, dtype=np.float64), np.array(proj, dtype=np.float64)
