"""The Envelope Brush: a WorkSpaceTool in the 3D Viewport's toolbar (Object Mode) with
Blender's paint conventions (LMB paints, Ctrl+LMB erases, F radius, Shift+Wheel depth)."""

import bpy
from bpy.props import IntProperty

from ..engine import preview


def draw_brush_settings(layout, brush, header=False):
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
                      "F for the radius, Shift+Wheel for the free-hand depth")
    bl_icon = "ops.generic.select_circle"
    bl_keymap = (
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
        from ..operators.paint_ops import brush_tip
        from ..operators.volume_ops import active_volume
        from ..envelope import painting
        import numpy as np
        brush = context.scene.mida.brush
        if brush.depth <= 0 and active_volume(context) is not None and context.region_data is not None:
            tip = brush_tip(context, active_volume(context), (event.mouse_region_x, event.mouse_region_y))
            if tip is not None:
                brush.depth = painting.view_depth(tip[0], np.array(context.region_data.view_matrix))
        return self.execute(context)

    def execute(self, context):
        brush = context.scene.mida.brush
        if brush.depth > 0:
            brush.depth *= 1.05 if self.direction > 0 else 1 / 1.05
        return {'FINISHED'}


class MIDA_PT_brush(bpy.types.Panel):
    bl_space_type = 'VIEW_3D'
    bl_region_type = 'UI'
    bl_category = "MIDA"
    bl_parent_id = "MIDA_PT_volume"
    bl_label = "Envelope Brush"

    def draw(self, context):
        layout = self.layout
        layout.operator("wm.tool_set_by_id", text="Envelope Brush", icon='BRUSH_DATA').name = "mida.envelope_brush"
        draw_brush_settings(layout, context.scene.mida.brush)
        row = layout.row(align=True)
        row.operator("mida.envelope_clear", text="Clear", icon='TRASH')
        row.operator("mida.envelope_to_mesh", text="To Mesh", icon='MESH_DATA')
        layout.operator("mida.pick_range", text="Pick Range (click)", icon='EYEDROPPER')


_draw_handle = None


def _draw_tip():
    """The brush tip while painting: a sphere's outline in the scene at the tip."""
    import gpu
    import numpy as np
    from gpu_extras.batch import batch_for_shader
    element = preview._element
    if element is None:
        return
    els = element.elements
    if not len(els):
        return
    local_to_world = np.linalg.inv(els.world_to_local[0])
    centre, r = local_to_world[:3, 3], float(els.radius[0])
    angles = np.linspace(0, 2 * np.pi, 49)
    rings = []
    for a, b in ((0, 1), (1, 2), (0, 2)):
        ring = np.zeros((49, 3))
        ring[:, a], ring[:, b] = np.cos(angles) * r, np.sin(angles) * r
        rings.append(ring + centre)
    shader = gpu.shader.from_builtin('UNIFORM_COLOR')
    color = tuple(bpy.context.scene.mida.brush.color) + (0.9,)
    gpu.state.blend_set('ALPHA')
    for ring in rings:
        batch = batch_for_shader(shader, 'LINE_STRIP', {"pos": ring.astype(np.float32)})
        shader.uniform_float("color", color)
        batch.draw(shader)
    gpu.state.blend_set('NONE')


classes = (MIDA_OT_brush_depth, MIDA_PT_brush)


def register():
    global _draw_handle
    for cls in classes:
        bpy.utils.register_class(cls)
    bpy.utils.register_tool(MIDA_WT_envelope_brush, separator=True)
    _draw_handle = bpy.types.SpaceView3D.draw_handler_add(_draw_tip, (), 'WINDOW', 'POST_VIEW')


def unregister():
    global _draw_handle
    if _draw_handle is not None:
        bpy.types.SpaceView3D.draw_handler_remove(_draw_handle, 'WINDOW')
        _draw_handle = None
    bpy.utils.unregister_tool(MIDA_WT_envelope_brush)
    for cls in reversed(classes):
        bpy.utils.unregister_class(cls)
