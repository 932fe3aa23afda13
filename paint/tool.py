"""The Envelope Brush: a WorkSpaceTool in the 3D Viewport's toolbar (Object Mode) with
Blender's paint conventions (LMB paints, Ctrl+LMB erases, F radius, Shift+Wheel depth), its
settings in the tool header and the N-panel, and the cursor it draws (the brush-tip preview's).
Registered by ui/ in the sidebar's order of panels."""

import bpy
from bpy.props import IntProperty
import numpy as np

from ..operators.volume_ops import active_volume
from ..ui.panels import MidaSubPanel
from . import geometry, preview
from .operators import brush_tip


def draw_grow_settings(layout, brush):
    """The Grow Label mode: an eyedropper, so no radius or erase."""
    layout.prop(brush, "grow_connectivity", expand=True)
    layout.prop(brush, "grow_use_envelope", toggle=True)


def draw_brush_settings(layout, brush, header=False):
    if brush.mode == 'GROW':
        if header:
            layout.prop(brush, "mode", text="")
            draw_grow_settings(layout.row(align=True), brush)
        else:
            layout.use_property_split = True
            layout.prop(brush, "mode")
            draw_grow_settings(layout.column(), brush)
        return
    if header:
        layout.prop(brush, "mode", text="")
        row = layout.row(align=True)
        row.prop(brush, "scene_radius" if brush.use_scene_radius else "radius", text="Radius")
        row.prop(brush, "use_scene_radius", text="", icon='LOCKED' if brush.use_scene_radius else 'UNLOCKED')
        layout.prop(brush, "negative", toggle=True)
        if brush.mode == 'SURFACE':
            layout.prop(brush, "flat", toggle=True)
        return
    layout.use_property_split = True
    layout.prop(brush, "mode")
    row = layout.row(align=True)
    row.prop(brush, "scene_radius" if brush.use_scene_radius else "radius")
    row.prop(brush, "use_scene_radius", text="", icon='LOCKED' if brush.use_scene_radius else 'UNLOCKED')
    layout.prop(brush, "negative")
    layout.prop(brush, "spacing", slider=True)
    layout.prop(brush, "color")
    if brush.mode == 'FREEHAND':
        layout.prop(brush, "depth")
    if brush.mode == 'SURFACE':
        layout.prop(brush, "flat")
        sub = layout.column()
        sub.active = brush.flat
        sub.prop(brush, "height", slider=True)
        layout.prop(brush, "penetration")


class MIDA_WT_envelope_brush(bpy.types.WorkSpaceTool):
    bl_space_type = 'VIEW_3D'
    bl_context_mode = 'OBJECT'
    bl_idname = "mida.envelope_brush"
    bl_label = "Envelope Brush"
    bl_description = ("Paint the active volume's envelope: click or drag to add, Ctrl to erase, "
                      "F for the radius, Shift+Wheel for the free-hand depth; in Grow Label mode a click "
                      "grows a label from the structure under it")
    bl_icon = "ops.generic.select_circle"
    bl_keymap = (
        ("mida.brush_hover", {"type": 'MOUSEMOVE', "value": 'ANY', "any": True}, None),
        ("mida.paint", {"type": 'LEFTMOUSE', "value": 'PRESS'}, {"properties": [("negative", False)]}),
        ("mida.paint", {"type": 'LEFTMOUSE', "value": 'PRESS', "ctrl": True}, {"properties": [("negative", True)]}),
        ("wm.radial_control", {"type": 'F', "value": 'PRESS'},
         {"properties": [("data_path_primary", "scene.mida.brush.radius")]}),
        ("mida.brush_depth", {"type": 'WHEELUPMOUSE', "value": 'PRESS', "shift": True},
         {"properties": [("direction", 1)]}),
        ("mida.brush_depth", {"type": 'WHEELDOWNMOUSE', "value": 'PRESS', "shift": True},
         {"properties": [("direction", -1)]}),
    )

    def draw_settings(context, layout, tool):
        draw_brush_settings(layout, context.scene.mida.brush, header=True)


class MIDA_OT_brush_depth(bpy.types.Operator):
    """Move the free-hand painting plane nearer or farther"""
    bl_idname = "mida.brush_depth"
    bl_label = "Brush Depth"
    bl_options = {'REGISTER'}

    direction: IntProperty(default=1)

    def invoke(self, context, event):
        brush = context.scene.mida.brush
        volume = active_volume(context)
        if brush.depth <= 0 and volume is not None and context.region_data is not None:
            tip = brush_tip(context, volume, (event.mouse_region_x, event.mouse_region_y))
            if tip is not None:
                brush.depth = geometry.view_depth(tip[0], np.array(context.region_data.view_matrix))
        return self.execute(context)

    def execute(self, context):
        brush = context.scene.mida.brush
        if brush.depth > 0:
            brush.depth *= 1.05 if self.direction > 0 else 1 / 1.05
        return {'FINISHED'}


class MIDA_PT_brush(MidaSubPanel, bpy.types.Panel):
    bl_label = "Envelope Brush"

    def draw(self, context):
        layout = self.layout
        layout.operator("wm.tool_set_by_id", text="Envelope Brush", icon='BRUSH_DATA').name = "mida.envelope_brush"
        draw_brush_settings(layout, context.scene.mida.brush)
        row = layout.row(align=True)
        row.operator("mida.envelope_clear", text="Clear", icon='TRASH')
        row.operator("mida.envelope_to_mesh", text="To Mesh", icon='MESH_DATA')
        layout.operator("mida.pick_range", text="Pick Range (click)", icon='EYEDROPPER')


_draw_handles = []


def _ring(centre, axis_a, axis_b, radius, segments=48):
    angles = np.linspace(0, 2 * np.pi, segments + 1)
    return (np.asarray(centre) + radius * (np.cos(angles)[:, None] * axis_a
                                           + np.sin(angles)[:, None] * axis_b)).astype(np.float32)


def _draw_lines(rings, color):
    import gpu
    from gpu_extras.batch import batch_for_shader
    shader = gpu.shader.from_builtin('UNIFORM_COLOR')
    gpu.state.blend_set('ALPHA')
    for ring in rings:
        batch = batch_for_shader(shader, 'LINE_STRIP', {"pos": ring})
        shader.uniform_float("color", color)
        batch.draw(shader)
    gpu.state.blend_set('NONE')


def tip_rings():
    """World rings of the tip: the ball a click encloses (three great circles) and its footprint
    where it enters the visible surface."""
    ball, cursor = preview.tip_ball(), preview.cursor()
    rings = []
    if ball is not None:
        axes = np.eye(3)
        rings += [_ring(ball.centre, axes[a], axes[b], ball.radius) for a, b in ((0, 1), (1, 2), (0, 2))]
    if cursor is not None and cursor.footprint is not None:
        point, normal, r = cursor.footprint
        n = np.asarray(normal) / np.linalg.norm(normal)
        a = np.cross(n, [0.0, 0.0, 1.0] if abs(n[2]) < 0.9 else [1.0, 0.0, 0.0])
        a /= np.linalg.norm(a)
        rings.append(_ring(point, a, np.cross(n, a), r))
    return rings


def cursor_ring():
    """The brush circle on screen around the mouse (region pixels), or None."""
    cursor = preview.cursor()
    if cursor is None:
        return None
    x, y = cursor.mouse
    ring = _ring((x, y, 0.0), np.array([1.0, 0, 0]), np.array([0, 1.0, 0]), cursor.radius_px)[:, :2]
    return np.ascontiguousarray(ring)


def _draw_tip_3d():
    rings = tip_rings()
    if rings:
        _draw_lines(rings, tuple(bpy.context.scene.mida.brush.color) + (0.9,))


def _draw_tip_2d():
    ring = cursor_ring()
    if ring is not None:
        _draw_lines([ring], tuple(bpy.context.scene.mida.brush.color) + (0.7,))


classes = (MIDA_OT_brush_depth, MIDA_PT_brush)


def register():
    for cls in classes:
        bpy.utils.register_class(cls)
    bpy.utils.register_tool(MIDA_WT_envelope_brush, separator=True)
    _draw_handles.append(bpy.types.SpaceView3D.draw_handler_add(_draw_tip_3d, (), 'WINDOW', 'POST_VIEW'))
    _draw_handles.append(bpy.types.SpaceView3D.draw_handler_add(_draw_tip_2d, (), 'WINDOW', 'POST_PIXEL'))


def unregister():
    while _draw_handles:
        bpy.types.SpaceView3D.draw_handler_remove(_draw_handles.pop(), 'WINDOW')
    bpy.utils.unregister_tool(MIDA_WT_envelope_brush)
    for cls in reversed(classes):
        bpy.utils.unregister_class(cls)
