"""View3D > Sidebar > MIDA > Animation: fly-through cameras, style sweeps, the frame range and output."""

import bpy

from .panels import MidaSubPanel


class MIDA_PT_animation(MidaSubPanel, bpy.types.Panel):
    bl_label = "Animation"
    bl_options = {'DEFAULT_CLOSED'}

    def draw(self, context):
        layout = self.layout
        scene = context.scene
        col = layout.column(align=True)
        col.label(text="Fly-through Camera", icon='CAMERA_DATA')
        for mode, text, icon in (('TURNTABLE', "Turntable", 'FILE_REFRESH'),
                                 ('ORBIT_DOLLY', "Orbit and Dolly to Cursor", 'VIEW_CAMERA'),
                                 ('FOLLOW_CURVE', "Follow Curve", 'CURVE_DATA')):
            col.operator("mida.flythrough", text=text, icon=icon).mode = mode
        layout.operator("mida.style_sweep", icon='KEYFRAME')
        layout.use_property_split = True
        col = layout.column(align=True)
        col.prop(scene, "frame_start", text="Frames Start")
        col.prop(scene, "frame_end", text="End")
        layout.prop(scene.render, "filepath", text="Output")
        layout.prop(scene.render.image_settings, "media_type", text="Media")


classes = (MIDA_PT_animation,)

register, unregister = bpy.utils.register_classes_factory(classes)
