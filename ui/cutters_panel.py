"""View3D > Sidebar > MIDA > Cutters: the objects that cut the active volume (operators/cutter_ops.py)."""

import bpy

from .panels import VolumeSubPanel


class MIDA_UL_cutters(bpy.types.UIList):
    def draw_item(self, context, layout, data, item, icon, active_data, active_propname, index):
        row = layout.row(align=True)
        row.prop(item, "enabled", text="", emboss=False, icon='CHECKBOX_HLT' if item.enabled else 'CHECKBOX_DEHLT')
        row.prop(item, "object", text="", emboss=False)
        row.label(text=item.bl_rna.properties["action"].enum_items[item.action].name)


class MIDA_PT_cutters(VolumeSubPanel, bpy.types.Panel):
    bl_label = "Cutters"
    bl_options = {'DEFAULT_CLOSED'}

    def draw(self, context):
        layout = self.layout
        obj = context.object
        cut = obj.mida_cut
        row = layout.row()
        row.template_list("MIDA_UL_cutters", "", cut, "cutters", cut, "active", rows=3)
        col = row.column(align=True)
        col.operator_menu_enum("mida.cutter_add", "shape", text="", icon='ADD')
        col.operator("mida.cutter_remove", text="", icon='REMOVE')
        if not 0 <= cut.active < len(cut.cutters):
            layout.label(text="Add a plane, box, sphere or cylinder", icon='INFO')
            return
        entry = cut.cutters[cut.active]
        layout.use_property_split = True
        layout.prop(entry, "object")
        layout.prop(entry, "shape")
        layout.prop(entry, "invert")
        layout.prop(entry, "action")
        layout.prop(entry, "use_cut_normal")
        if entry.action == 'INSIDE':
            layout.prop(entry, "combine")
            return
        layout.prop(entry, "cap")
        if entry.cap == 'GREY':
            col = layout.column(align=True)
            col.prop(entry, "cap_level")
            col.prop(entry, "cap_window")


classes = (MIDA_UL_cutters, MIDA_PT_cutters)

register, unregister = bpy.utils.register_classes_factory(classes)
