"""Fly-throughs (Add > Camera > MIDA Fly-through, MIDA > Animation) and keyframed style sweeps.

The camera path is computed by engine/camera_paths.py (bpy-free) and keyframed one key a
frame, so each frame shows exactly the computed camera and `-f N` equals frame N of `-a`.
"""

import math

import bpy
import numpy as np
from bpy.props import BoolProperty, EnumProperty, FloatProperty, FloatVectorProperty, IntProperty, StringProperty
from mathutils import Matrix

from ..engine import camera_paths, framing, snapshot, volume_cache
from . import view_framing, window_presets
from .view_framing import frame_aspect

CAMERA_NAME = "MIDA Fly-through Camera"
EASING_ITEMS = (
    ('LINEAR', "Linear", "Constant speed"),
    ('EASE_IN', "Ease In", "Start slowly"),
    ('EASE_OUT', "Ease Out", "End slowly"),
    ('EASE_IN_OUT', "Ease In and Out", "Start and end slowly"),
)


class FlythroughError(Exception):
    pass


def scene_volume(context, name=""):
    """The named volume object, else the active one, else the scene's first volume."""
    if name:
        obj = bpy.data.objects.get(name)
        if obj is None or obj.type != 'VOLUME':
            raise FlythroughError(f"no volume object named {name!r}")
        return obj
    obj = context.object
    if obj is not None and obj.type == 'VOLUME':
        return obj
    obj = next((o for o in context.scene.objects if o.type == 'VOLUME'), None)
    if obj is None:
        raise FlythroughError("the scene has no volume to frame")
    return obj


def volume_framing(obj):
    """(points to frame, box corners) in world space: what the volume's styles show (its visible macro
    cells: view_framing.volume_content; the whole box where nothing is visible), and the box the engine
    renders, which the clip range keeps."""
    entry = volume_cache.get(snapshot.volume_file(obj.data), obj.data.mida.grid_name)
    if entry.error:
        raise FlythroughError(f"{obj.name}: {entry.error}")
    points, corners, _ = view_framing.volume_content(obj, entry)
    return points, corners


def curve_points(obj, depsgraph):
    """World points of a curve object's first spline, in order, as Blender evaluates it."""
    evaluated = obj.evaluated_get(depsgraph)
    mesh = evaluated.to_mesh()
    try:
        points = np.array([obj.matrix_world @ v.co for v in mesh.vertices], np.float64)
    finally:
        evaluated.to_mesh_clear()
    if len(points) < 2:
        raise FlythroughError(f"the curve {obj.name} has fewer than two points")
    return points


def keyframe_camera(cam, path, frame_start):
    """One location and rotation key a frame (Euler kept continuous from frame to frame)."""
    cam.animation_data_clear()
    cam.rotation_mode = 'XYZ'
    previous = None
    for number, matrix in enumerate(path):
        world = Matrix(matrix.tolist())
        cam.location = world.to_translation()
        euler = world.to_euler('XYZ', previous) if previous is not None else world.to_euler('XYZ')
        cam.rotation_euler = previous = euler
        cam.keyframe_insert("location", frame=frame_start + number)
        cam.keyframe_insert("rotation_euler", frame=frame_start + number)


def ensure_camera(scene, name):
    cam = bpy.data.objects.get(name)
    if cam is None or cam.type != 'CAMERA':
        cam = bpy.data.objects.new(name, bpy.data.cameras.new(name))
    if cam.name not in scene.collection.all_objects:
        scene.collection.objects.link(cam)
    cam.parent = None
    return cam


def make_flythrough(context, mode='TURNTABLE', frame_start=1, frames=120, easing='LINEAR', volume="",
                    camera=CAMERA_NAME, fov=30.0, margin=1.05, elevation=15.0, start_angle=0.0, clockwise=False,
                    target=(0.0, 0.0, 0.0), orbit_angle=90.0, end_distance=0.2, curve="", look_at='PATH',
                    look_target=""):
    """Keyframe a fly-through camera; returns it. FlythroughError (one line) changes nothing."""
    scene = context.scene
    aspect = frame_aspect(scene)
    content = corners = None
    if mode in ('TURNTABLE', 'ORBIT_DOLLY') or look_at == 'VOLUME':
        content, corners = volume_framing(scene_volume(context, volume))
    if mode == 'TURNTABLE':
        path = camera_paths.turntable(content, frames, elevation, start_angle, clockwise, fov, aspect, margin, easing)
    elif mode == 'ORBIT_DOLLY':
        start = camera_paths.start_distance(content, start_angle, elevation, fov, aspect, margin)
        path = camera_paths.orbit_dolly(content, target, frames, start_angle, orbit_angle, elevation,
                                        end_distance * start, fov, aspect, margin, easing)
    elif mode == 'FOLLOW_CURVE':
        obj = bpy.data.objects.get(curve)
        if obj is None or obj.type != 'CURVE':
            raise FlythroughError(f"no curve object named {curve!r}" if curve else "choose a curve to follow")
        aim = None
        if look_at == 'TARGET':
            aim_obj = bpy.data.objects.get(look_target)
            if aim_obj is None:
                raise FlythroughError(f"no target object named {look_target!r}" if look_target else
                                      "choose an object to look at")
            aim = np.array(aim_obj.matrix_world.translation)
        elif look_at == 'VOLUME':
            aim = framing.box_centre(content)
        points = curve_points(obj, context.evaluated_depsgraph_get())
        try:
            path = camera_paths.follow_curve(points, frames, aim, easing)
        except ValueError as exc:
            raise FlythroughError(f"the curve {curve}: {exc}") from None
        if corners is None:
            corners = points        # clip range from the curve when no volume is framed
    else:
        raise FlythroughError(f"unknown fly-through mode {mode!r}")
    cam = ensure_camera(scene, camera or CAMERA_NAME)
    cam.data.lens_unit = 'FOV'
    cam.data.sensor_fit = 'AUTO'
    cam.data.angle = math.radians(fov)
    cam.data.clip_start, cam.data.clip_end = camera_paths.clip_range(path, corners)
    keyframe_camera(cam, path, frame_start)
    scene.camera = cam
    scene.frame_start, scene.frame_end = frame_start, frame_start + frames - 1
    scene.frame_set(frame_start)
    return cam


class MIDA_OT_flythrough(bpy.types.Operator):
    """Keyframe a camera that circles the volume, flies into a point, or follows a curve; sets the
    scene's frame range"""
    bl_idname = "mida.flythrough"
    bl_label = "MIDA Fly-through"
    bl_options = {'REGISTER', 'UNDO'}

    mode: EnumProperty(name="Mode", items=(
        ('TURNTABLE', "Turntable", "Circle the volume at the distance that frames it"),
        ('ORBIT_DOLLY', "Orbit and Dolly", "Orbit while flying in to the target point"),
        ('FOLLOW_CURVE', "Follow Curve", "Move along a curve object"),
    ), default='TURNTABLE')
    frame_start: IntProperty(name="Start Frame", default=1, min=-1048574, max=1048574)
    frames: IntProperty(name="Frames", description="Length of the shot", default=120, min=1, max=100000)
    easing: EnumProperty(name="Easing", items=EASING_ITEMS, default='LINEAR')
    volume: StringProperty(name="Volume", description="Volume to frame (empty: the active or first volume)")
    camera: StringProperty(name="Camera", description="Camera object to create or re-keyframe", default=CAMERA_NAME)
    fov: FloatProperty(name="Field of View", description="Along the frame's longer side, degrees",
                       default=30.0, min=1.0, max=170.0)
    margin: FloatProperty(name="Margin", description="Space around the subject: 1 touches the frame's narrower side",
                          default=1.05, min=1.0, max=10.0)
    elevation: FloatProperty(name="Elevation", description="Degrees above the horizon", default=15.0,
                             min=-89.0, max=89.0)
    start_angle: FloatProperty(name="Start Angle", description="Azimuth of the first frame: 0 front (-Y), 90 from +X",
                               default=0.0)
    clockwise: BoolProperty(name="Clockwise", description="Turn clockwise seen from above", default=False)
    target: FloatVectorProperty(name="Target", description="World point to fly into (default: the 3D cursor)",
                                size=3, subtype='XYZ')
    orbit_angle: FloatProperty(name="Orbit Angle", description="Degrees the camera circles while flying in",
                               default=90.0, min=-720.0, max=720.0)
    end_distance: FloatProperty(name="End Distance", description="Final distance to the target, as a fraction of "
                                "the framing distance", default=0.2, min=0.001, max=1.0)
    curve: StringProperty(name="Curve", description="Curve object to follow")
    look_at: EnumProperty(name="Look At", items=(
        ('PATH', "Along Path", "Look ahead along the curve"),
        ('TARGET', "Target Object", "Look at an object"),
        ('VOLUME', "Volume Centre", "Look at the framed volume's centre"),
    ), default='PATH')
    look_target: StringProperty(name="Target Object", description="Object the camera looks at (Look At: Target)")

    def invoke(self, context, event):
        if not self.properties.is_property_set("target"):
            self.target = context.scene.cursor.location
        if not self.properties.is_property_set("frame_start"):
            self.frame_start = context.scene.frame_start
        return self.execute(context)

    def draw(self, context):
        layout = self.layout
        layout.use_property_split = True
        layout.prop(self, "mode")
        col = layout.column(align=True)
        col.prop(self, "frame_start")
        col.prop(self, "frames")
        layout.prop(self, "easing")
        layout.prop_search(self, "camera", bpy.data, "objects")
        layout.prop(self, "fov")
        if self.mode != 'FOLLOW_CURVE':
            layout.prop_search(self, "volume", context.scene, "objects")
            layout.prop(self, "margin")
            layout.prop(self, "elevation")
            layout.prop(self, "start_angle")
        if self.mode == 'TURNTABLE':
            layout.prop(self, "clockwise")
        elif self.mode == 'ORBIT_DOLLY':
            layout.prop(self, "target")
            layout.prop(self, "orbit_angle")
            layout.prop(self, "end_distance")
        else:
            layout.prop_search(self, "curve", bpy.data, "objects")
            layout.prop(self, "look_at")
            if self.look_at == 'TARGET':
                layout.prop_search(self, "look_target", bpy.data, "objects")
            elif self.look_at == 'VOLUME':
                layout.prop_search(self, "volume", context.scene, "objects")

    def execute(self, context):
        try:
            make_flythrough(context, self.mode, self.frame_start, self.frames, self.easing, self.volume, self.camera,
                            self.fov, self.margin, self.elevation, self.start_angle, self.clockwise,
                            tuple(self.target), self.orbit_angle, self.end_distance, self.curve, self.look_at,
                            self.look_target)
        except FlythroughError as exc:
            self.report({'ERROR'}, str(exc))
            return {'CANCELLED'}
        return {'FINISHED'}


# -- style sweep ----------------------------------------------------------------------------

SWEPT_TYPES = {'FLOAT', 'INT', 'BOOLEAN', 'ENUM'}    # keyframable values; the ramp texture is handled apart


def _style_values(style):
    """Every keyframable setting of a region style (mode, range, colours, shading ...), arrays as tuples."""
    values = {}
    for prop in style.bl_rna.properties:
        if prop.identifier == "rna_type" or prop.is_readonly or prop.type not in SWEPT_TYPES:
            continue
        value = getattr(style, prop.identifier)
        values[prop.identifier] = tuple(value) if getattr(prop, "is_array", False) else value
    return values


def _set_style(style, values):
    for name, value in values.items():
        setattr(style, name, value)


def _ramp_points(style):
    """(position, r, g, b, a) of the style's colour ramp, or None without a ramp texture."""
    if style.ramp is None or style.ramp.color_ramp is None:
        return None
    return tuple((e.position, *e.color) for e in style.ramp.color_ramp.elements)


def preset_values(style, name):
    """(values, ramp points) that the window preset `name` gives this style, computed on a scratch
    copy of it: presets may set the mode, the shading and the colour ramp, and nothing of the real
    style (or its ramp texture) may change before the sweep is keyed."""
    if window_presets.preset_path(name) is None:
        raise FlythroughError(f"no window preset named {name!r}")
    probe = bpy.data.volumes.new(".MIDA preset probe")
    try:
        scratch = probe.mida.outside
        _set_style(scratch, _style_values(style))        # presets that leave a value keep this style's
        points = _ramp_points(style)
        if points is not None:
            scratch.set_ramp(points)
        window_presets.apply_window_preset(scratch, name)
        return _style_values(scratch), _ramp_points(scratch)
    finally:
        texture = probe.mida.outside.ramp
        bpy.data.volumes.remove(probe)
        if texture is not None and texture.users == 0:
            bpy.data.textures.remove(texture)


_EASING_KEYS = {'LINEAR': ('LINEAR', 'AUTO'), 'EASE_IN': ('CUBIC', 'EASE_IN'), 'EASE_OUT': ('CUBIC', 'EASE_OUT'),
                'EASE_IN_OUT': ('CUBIC', 'EASE_IN_OUT')}


def _key_interpolation(owner, paths, frames, easing):
    """Interpolation of the keys this sweep put at `frames` on owner's F-curves for `paths`
    (booleans and enums stay stepped: they switch at the last frame)."""
    from bpy_extras import anim_utils
    channels = anim_utils.animdata_get_channelbag_for_assigned_slot(owner.animation_data)
    for fcurve in channels.fcurves:
        if fcurve.data_path in paths:
            for key in fcurve.keyframe_points:
                if round(key.co.x) in frames and key.interpolation != 'CONSTANT':
                    key.interpolation, key.easing = _EASING_KEYS[easing]


def _sweep_ramp(style, start, end, frames, easing):
    """Key the ramp's points from start to end when both have a ramp of the same number of points;
    otherwise the end's ramp is used throughout (a ramp's structure cannot be interpolated).
    Returns the number of points keyed."""
    if end is None:
        return 0
    if start is None or len(start) != len(end):
        style.set_ramp(end)
        return 0
    texture = style.set_ramp(start)         # the style's own texture (a shared one is copied first)
    elements = texture.color_ramp.elements
    for frame, points in zip(frames, (start, end)):
        for element, (position, r, g, b, a) in zip(elements, points):
            element.position, element.color = position, (r, g, b, a)
            element.keyframe_insert("position", frame=frame)
            element.keyframe_insert("color", frame=frame)
    _key_interpolation(texture, {f"color_ramp.elements[{i}].{p}" for i in range(len(end)) for p in ("position", "color")},
                       set(frames), easing)
    return len(end)


def make_style_sweep(context, volume="", region='OUTSIDE', from_preset='CURRENT', to_preset="CT Bone", frame_start=1,
                     frames=48, easing='EASE_IN_OUT'):
    """Keyframe a region style from one preset (or its current values) to another over `frames` frames.
    Only what differs is keyed: numbers eased, modes and switches at the last frame, the colour
    ramp's points when both ramps have as many. Returns the number of settings keyed."""
    if frames < 2:
        raise FlythroughError("a sweep needs at least two frames")
    obj = scene_volume(context, volume)
    volume_data = obj.data
    regions = ('outside', 'inside') if region == 'BOTH' else (region.lower(),)
    frame_end = frame_start + frames - 1
    plans = []
    for name in regions:        # everything computed before anything changes
        style = getattr(volume_data.mida, name)
        start = (_style_values(style), _ramp_points(style)) if from_preset == 'CURRENT' else \
            preset_values(style, from_preset)
        plans.append((name, style, start, preset_values(style, to_preset)))
    keyed = 0
    for name, style, (start, start_ramp), (end, end_ramp) in plans:
        changed = [p for p in end if start[p] != end[p]]
        _set_style(style, {p: end[p] for p in end if p not in changed})     # the same at both ends: set, not keyed
        for frame, values in ((frame_start, start), (frame_end, end)):
            _set_style(style, {p: values[p] for p in changed})
            for prop in changed:
                style.keyframe_insert(prop, frame=frame)
        if changed:
            _key_interpolation(volume_data, {f"mida.{name}.{p}" for p in changed}, {frame_start, frame_end}, easing)
        keyed += len(changed) + _sweep_ramp(style, start_ramp, end_ramp, (frame_start, frame_end), easing)
    volume_data.mida.ranges_initialized = True
    scene = context.scene
    scene.frame_end = max(scene.frame_end, frame_end)
    scene.frame_set(scene.frame_current)
    return keyed


class MIDA_OT_style_sweep(bpy.types.Operator):
    """Keyframe the region style sweeping from one window preset (or the current style) to another"""
    bl_idname = "mida.style_sweep"
    bl_label = "Keyframe Style Sweep"
    bl_options = {'REGISTER', 'UNDO'}

    volume: StringProperty(name="Volume", description="Volume object (empty: the active or first volume)")
    region: EnumProperty(name="Region", items=(('OUTSIDE', "Outside", ""), ('INSIDE', "Inside", ""),
                                               ('BOTH', "Both", "")), default='OUTSIDE')
    from_preset: StringProperty(name="From", description="Window preset to start from ('CURRENT': the style now)",
                                default='CURRENT')
    to_preset: StringProperty(name="To", description="Window preset to end at", default="CT Bone")
    frame_start: IntProperty(name="Start Frame", default=1, min=-1048574, max=1048574)
    frames: IntProperty(name="Frames", default=48, min=2, max=100000)
    easing: EnumProperty(name="Easing", items=EASING_ITEMS, default='EASE_IN_OUT')

    def invoke(self, context, event):
        if not self.properties.is_property_set("frame_start"):
            self.frame_start = context.scene.frame_current
        return self.execute(context)

    def draw(self, context):
        layout = self.layout
        layout.use_property_split = True
        layout.prop_search(self, "volume", context.scene, "objects")
        layout.prop(self, "region")
        layout.prop(self, "from_preset")
        layout.prop(self, "to_preset")
        layout.label(text="Presets: " + ", ".join(window_presets.preset_names()))
        col = layout.column(align=True)
        col.prop(self, "frame_start")
        col.prop(self, "frames")
        layout.prop(self, "easing")

    def execute(self, context):
        try:
            keyed = make_style_sweep(context, self.volume, self.region, self.from_preset, self.to_preset,
                                     self.frame_start, self.frames, self.easing)
        except FlythroughError as exc:
            self.report({'ERROR'}, str(exc))
            return {'CANCELLED'}
        if not keyed:
            self.report({'WARNING'}, f"{self.to_preset} gives the style it starts from: nothing keyed")
        return {'FINISHED'}


def _camera_menu(self, context):
    self.layout.operator(MIDA_OT_flythrough.bl_idname, text="MIDA Fly-through", icon='CAMERA_DATA')


classes = (MIDA_OT_flythrough, MIDA_OT_style_sweep)


def register():
    for cls in classes:
        bpy.utils.register_class(cls)
    bpy.types.VIEW3D_MT_camera_add.append(_camera_menu)


def unregister():
    bpy.types.VIEW3D_MT_camera_add.remove(_camera_menu)
    for cls in reversed(classes):
        bpy.utils.unregister_class(cls)
