"""Painting the envelope: the stroke operator (explicit arguments, one undo step), the modal
tool operator that gathers mouse input (or, in the brush's Grow Label mode, grows a label where
it is clicked: grow_click), the hover preview and the range eyedropper.
Geometry lives in geometry.py, the picks in pick.py."""

import bpy
import numpy as np
from bpy.props import BoolProperty, CollectionProperty, EnumProperty, FloatProperty, FloatVectorProperty

from ..engine import snapshot
from ..envelope import field
from ..operators.envelope_ops import ensure_envelope, envelope_threshold, is_linked
from ..operators.label_ops import grow_at, seed_in_view
from ..operators.volume_ops import VolumeOperator, active_volume
from . import geometry, pick, preview
from .props import STROKE_MODES


class MIDA_StrokePoint(bpy.types.PropertyGroup):
    """One sample of a stroke: where the brush tip was (world), its surface normal and radius;
    for the 2D envelope, the position in the camera frame."""
    location: FloatVectorProperty(name="Location", size=3, subtype='XYZ')
    normal: FloatVectorProperty(name="Normal", size=3, default=(0.0, 0.0, 1.0))
    radius: FloatProperty(name="Radius", default=0.1, min=0.0,
                          description="Radius of the ball this point encloses, in world units "
                          "(in frame heights for the 2D envelope); the element is made larger to match")
    frame: FloatVectorProperty(name="Frame Position", size=2, description="Camera-frame position (2D mode)")


def stroke_entry(location=(0.0, 0.0, 0.0), normal=(0.0, 0.0, 1.0), radius=0.1, frame=(0.0, 0.0)):
    """One item of MIDA_OT_paint_stroke's `stroke` argument (Blender wants every key); radius is
    that of the ball the point encloses."""
    return {"name": "", "location": tuple(location), "normal": tuple(normal), "radius": float(radius),
            "frame": tuple(frame)}


def region_view(context):
    """World->view, projection and size of the 3D view region in context."""
    rv3d, region = context.region_data, context.region
    return (np.array(rv3d.view_matrix, np.float64), np.array(rv3d.window_matrix, np.float64),
            region.width, region.height)


def brush_tip(context, volume_obj, mouse, brush=None):
    """(world location, world radius, normal) of the brush tip under the mouse, or None; the
    cursor follows it."""
    tip = pick.tip_for_view(volume_obj, mouse, brush or context.scene.mida.brush, *region_view(context))
    if tip is None:
        return None
    preview.set_cursor(tip.cursor)
    return tip.location, tip.radius, tip.normal


def add_stroke(volume_obj, points, negative=False, flat=False, height=geometry.FLAT_HEIGHT,
               spacing=geometry.SPACING, stiffness=field.DEFAULT_STIFFNESS):
    """Add metaball elements along a stroke to the volume's envelope; returns the number added.

    points: (world location, normal, radius), radius that of the ball each point encloses (the
    brush size); the element radius is larger by 1 / field.enclosed_fraction. Spacing is a
    fraction of that enclosed radius."""
    env = ensure_envelope(volume_obj)
    if is_linked(env):
        raise ValueError("the envelope is linked from a library and cannot be painted")
    if not points:
        return 0
    grow = field.element_radius(1.0, env.data.threshold, stiffness)     # ValueError: encloses nothing
    locations = np.array([p[0] for p in points], np.float64)
    radius = float(np.mean([p[2] for p in points]))
    placed = geometry.spaced_points(locations, max(spacing * radius, 1e-9)) if len(points) > 1 else locations
    to_local = np.linalg.inv(np.array(env.matrix_world))
    scale = float(np.cbrt(abs(np.linalg.det(np.array(env.matrix_world)[:3, :3])))) or 1.0
    rotation_to_local = np.linalg.inv(np.array(env.matrix_world)[:3, :3] / scale)
    count = 0
    for location in placed:
        nearest = int(np.argmin(np.linalg.norm(locations - location, axis=1)))
        _, normal, r = points[nearest]
        element = env.data.elements.new(type='ELLIPSOID' if flat else 'BALL')
        element.co = tuple(to_local[:3, :3] @ location + to_local[:3, 3])
        element.radius = r * grow / scale
        element.stiffness = stiffness
        element.use_negative = negative
        if flat:
            local_normal = rotation_to_local @ np.asarray(normal, np.float64)
            element.rotation = geometry.rotation_to(local_normal)
            element.size_x = element.size_y = 1.0
            element.size_z = height
        count += 1
    env.data.update_tag()
    return count


def add_screen_stroke(scene, frames, radius, negative=False, spacing=geometry.SPACING):
    """Add 2D envelope circles along a path of camera-frame positions; radius is the enclosed one
    (frame heights), the circles' falloff radius is larger to match."""
    path = np.array([[u, v, 0.0] for u, v in frames], np.float64)
    placed = geometry.spaced_points(path, max(spacing * radius, 1e-9)) if len(path) > 1 else path
    falloff_radius = screen_falloff_radius(scene, radius)
    for u, v, _ in placed:
        stroke = scene.mida.screen_strokes.add()
        stroke.location, stroke.radius, stroke.use_negative = (u, v), falloff_radius, negative
    scene.update_tag()
    return len(placed)


def screen_falloff_radius(scene, enclosed):
    """A 2D stroke's radius that encloses `enclosed` (the metaball falloff in 2D, at the strength
    new strokes get)."""
    return field.element_radius(enclosed, scene.mida.screen_threshold, field.DEFAULT_STIFFNESS)


class MIDA_OT_paint_stroke(VolumeOperator, bpy.types.Operator):
    """Add a brush stroke to the active volume's envelope (one undo step); each point's radius is
    the radius of the ball it encloses"""
    bl_idname = "mida.paint_stroke"
    bl_label = "Envelope Stroke"

    mode: EnumProperty(name="Mode", items=STROKE_MODES, default='SURFACE')
    stroke: CollectionProperty(type=MIDA_StrokePoint, name="Stroke")
    negative: BoolProperty(name="Erase", default=False)
    flat: BoolProperty(name="Flat Brush", default=False)
    height: FloatProperty(name="Height", default=geometry.FLAT_HEIGHT, min=0.01, max=1.0)
    spacing: FloatProperty(name="Spacing", default=geometry.SPACING, min=0.05, max=2.0)
    stiffness: FloatProperty(name="Stiffness", default=field.DEFAULT_STIFFNESS, min=0.1, max=10.0)

    def execute(self, context):
        if len(self.stroke) == 0:
            self.report({'ERROR'}, "the stroke has no points")
            return {'CANCELLED'}
        if self.mode == 'SCREEN':
            try:
                add_screen_stroke(context.scene, [tuple(p.frame) for p in self.stroke],
                                  float(np.mean([p.radius for p in self.stroke])), self.negative, self.spacing)
            except ValueError as exc:
                self.report({'ERROR'}, str(exc))
                return {'CANCELLED'}
            return {'FINISHED'}
        points = [(tuple(p.location), tuple(p.normal), p.radius) for p in self.stroke]
        try:
            add_stroke(active_volume(context), points, self.negative, self.flat and self.mode == 'SURFACE',
                       self.height, self.spacing, self.stiffness)
        except ValueError as exc:
            self.report({'ERROR'}, str(exc))
            return {'CANCELLED'}
        return {'FINISHED'}


def camera_frame_position(context, mouse):
    """Normalised camera-frame coordinates of a mouse position in the camera view."""
    scene = context.scene
    view, proj, width, height = region_view(context)
    origin, direction, _ = geometry.mouse_ray(*mouse, view, proj, width, height)
    depsgraph = context.evaluated_depsgraph_get()
    from ..engine.render_engine import render_rect
    full, _ = render_rect(scene.render)
    cam_view, cam_proj = snapshot.camera_matrices(depsgraph, scene.camera, *full)
    clip = cam_proj @ cam_view @ np.append(origin + direction, 1.0)
    return (clip[0] / clip[3] * 0.5 + 0.5, clip[1] / clip[3] * 0.5 + 0.5)


def update_preview(context, volume_obj, mouse, negative=False):
    """Show what the brush would enclose at this mouse position; returns the sample or None
    (also when the threshold is so high that a brush element encloses nothing)."""
    try:
        return _update_preview(context, volume_obj, mouse, negative)
    except ValueError:
        preview.clear()
        return None


def _update_preview(context, volume_obj, mouse, negative):
    brush = context.scene.mida.brush
    if brush.mode == 'GROW':        # an eyedropper: nothing to preview
        preview.clear()
        return None
    if brush.mode == 'SCREEN':
        if context.scene.camera is None:
            return None
        frame = camera_frame_position(context, mouse)
        radius = brush.radius / max(context.region.height, 1)
        preview.show_circle(frame, screen_falloff_radius(context.scene, radius), negative=negative)
        preview.set_cursor(preview.Cursor(tuple(mouse), brush.radius))
        return (0.0, 0.0, 0.0), (0.0, 0.0, 1.0), radius, frame
    tip = brush_tip(context, volume_obj, mouse, brush)
    if tip is None:
        return None
    location, radius, normal = tip
    flat = brush.flat and brush.mode == 'SURFACE'
    preview.show_element(volume_obj.name, location, radius, threshold=envelope_threshold(volume_obj),
                         kind=field.ELLIPSOID if flat else field.BALL,
                         negative=negative, size=(1.0, 1.0, brush.height),
                         rotation=geometry.rotation_to(normal) if flat else (1, 0, 0, 0))
    return tuple(location), tuple(normal), radius, (0.0, 0.0)


def grow_click(context, volume_obj, mouse, view=None):
    """The Envelope Brush's Grow Label mode: one click picks the visible surface under region pixel
    `mouse` and grows a label there (mida.grow_label, the brush's connectivity and Inside Envelope).
    view: (world->view, projection, width, height), default the context's 3D view region.
    Returns (the grow's result, a message for the user, empty where it ran)."""
    view, proj, width, height = region_view(context) if view is None else view
    location = seed_in_view(volume_obj, mouse, view, proj, width, height)
    if location is None:
        return {'CANCELLED'}, "nothing visible under the cursor"
    brush = context.scene.mida.brush
    try:
        result = grow_at(volume_obj, location, brush.grow_connectivity, brush.grow_use_envelope)
    except RuntimeError as exc:     # without a window, bpy.ops raises what the grow reported
        return {'CANCELLED'}, str(exc).removeprefix("Error: ").strip()
    return result, ""


class MIDA_OT_brush_hover(bpy.types.Operator):
    """Live preview of the Envelope Brush under the mouse (runs on mouse moves while the tool is active)"""
    bl_idname = "mida.brush_hover"
    bl_label = "Envelope Brush Preview"
    bl_options = {'INTERNAL'}

    def invoke(self, context, event):
        obj = active_volume(context)
        if obj is not None and context.region_data is not None:
            update_preview(context, obj, (event.mouse_region_x, event.mouse_region_y), event.ctrl)
            context.area.tag_redraw()
        return {'PASS_THROUGH'}


class MIDA_OT_paint(bpy.types.Operator):
    """Paint the envelope: click for one element, drag for a stroke; Ctrl erases"""
    bl_idname = "mida.paint"
    bl_label = "Paint Envelope"
    bl_options = {'REGISTER'}

    negative: BoolProperty(name="Erase", default=False, options={'SKIP_SAVE'})

    @classmethod
    def poll(cls, context):
        return active_volume(context) is not None and context.region_data is not None

    def _sample(self, context, event):
        sample = update_preview(context, self.volume, (event.mouse_region_x, event.mouse_region_y), self.negative)
        if sample is not None:
            self.points.append(sample)

    def invoke(self, context, event):
        self.volume = active_volume(context)
        if context.scene.mida.brush.mode == 'GROW':
            result, message = grow_click(context, self.volume, (event.mouse_region_x, event.mouse_region_y))
            if message:
                self.report({'WARNING'}, message)
            # the grow runs on as its own modal operator (and undo step)
            return {'FINISHED'} if result & {'FINISHED', 'RUNNING_MODAL'} else {'CANCELLED'}
        self.points = []
        self._sample(context, event)
        context.window_manager.modal_handler_add(self)
        context.area.tag_redraw()
        return {'RUNNING_MODAL'}

    def modal(self, context, event):
        if event.type == 'MOUSEMOVE':
            self._sample(context, event)
            context.area.tag_redraw()
        elif event.type == 'LEFTMOUSE' and event.value == 'RELEASE':
            preview.clear()
            self._commit(context)
            context.area.tag_redraw()
            return {'FINISHED'}
        elif event.type in {'ESC', 'RIGHTMOUSE'}:
            preview.clear()
            context.area.tag_redraw()
            return {'CANCELLED'}
        return {'RUNNING_MODAL'}

    def _commit(self, context):
        if not self.points:
            return
        brush = context.scene.mida.brush
        stroke = [stroke_entry(*p) for p in self.points]
        bpy.ops.mida.paint_stroke(mode=brush.mode, stroke=stroke, negative=self.negative, flat=brush.flat,
                                  height=brush.height, spacing=brush.spacing)


class MIDA_OT_pick_range(VolumeOperator, bpy.types.Operator):
    """Click a structure to set the visible range of a region around its value"""
    bl_idname = "mida.pick_range"
    bl_label = "Pick Range"

    location: FloatVectorProperty(name="Location", size=3, subtype='XYZ',
                                  description="World point to sample (set by clicking)")
    region: EnumProperty(name="Region", items=[('OUTSIDE', "Outside", ""), ('INSIDE', "Inside", "")],
                         default='OUTSIDE')

    def invoke(self, context, event):
        obj = active_volume(context)
        entry, index_to_world = pick.volume_geometry(obj)
        if entry is None:
            self.report({'ERROR'}, "the volume could not be loaded")
            return {'CANCELLED'}
        view, proj, width, height = region_view(context)
        origin, direction, length = geometry.mouse_ray(event.mouse_region_x, event.mouse_region_y,
                                                       view, proj, width, height)
        hit = pick.first_visible(obj, entry.grid.values, index_to_world, origin, direction, length)
        if hit is None:
            self.report({'WARNING'}, "nothing visible under the cursor")
            return {'CANCELLED'}
        self.location = hit
        return self.execute(context)

    def execute(self, context):
        obj = active_volume(context)
        entry, index_to_world = pick.volume_geometry(obj)
        if entry is None:
            self.report({'ERROR'}, "the volume could not be loaded")
            return {'CANCELLED'}
        low, high = geometry.range_around(entry.grid.values, index_to_world, self.location,
                                 (entry.grid.value_min, entry.grid.value_max))
        style = obj.data.mida.inside if self.region == 'INSIDE' else obj.data.mida.outside
        style.range_low, style.range_high = low, high
        obj.data.mida.ranges_initialized = True
        return {'FINISHED'}


classes = (MIDA_StrokePoint, MIDA_OT_paint_stroke, MIDA_OT_brush_hover, MIDA_OT_paint, MIDA_OT_pick_range)

register, unregister = bpy.utils.register_classes_factory(classes)
