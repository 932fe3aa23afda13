"""View3D > Sidebar > MIDA > Labels: the active volume's labels (grown masks and imported label maps),
grow, import, extract, remove."""

import bpy

from .. import modes
from .panels import VolumeSubPanel


class MIDA_UL_labels(bpy.types.UIList):
    """The labels: shown or hidden, colour, opacity, name, voxels, isolate; the list's filter field
    searches the names (filter_items), for the long lists of an imported segmentation."""

    def draw_item(self, context, layout, data, item, icon, active_data, active_propname, index):
        row = layout.row(align=True)
        row.prop(item, "show", text="", emboss=False, icon='HIDE_OFF' if item.show else 'HIDE_ON')
        row.prop(item, "color", text="")
        row.prop(item, "name", text="", emboss=False)
        row.prop(item, "opacity", text="", slider=True)
        row.label(text=f"{item.voxel_count:,} vx")
        row.operator("mida.isolate_label", text="", icon='SOLO_ON', emboss=False).label_index = index

    def filter_items(self, context, data, propname):
        return filtered_labels(getattr(data, propname), self.filter_name, self.use_filter_sort_alpha,
                               self.bitflag_filter_item)


def filtered_labels(labels, pattern, sort_by_name, flag):
    """(filter flags, order) of a label list for a UIList: the labels whose name matches the pattern
    (Blender's own name filter: '*' wildcards, case-insensitive; empty shows all), by name where asked."""
    helper = bpy.types.UI_UL_list
    flags = helper.filter_items_by_name(pattern, flag, labels, "name") if pattern else []
    order = helper.sort_items_by_name(labels, "name") if sort_by_name else []
    return flags, order


class MIDA_PT_labels(VolumeSubPanel, bpy.types.Panel):
    bl_label = "Labels"
    bl_options = {'DEFAULT_CLOSED'}

    def draw(self, context):
        layout = self.layout
        volume = context.object.data
        layout.prop(volume.mida, "region_source", expand=True)
        row = layout.row()
        row.template_list("MIDA_UL_labels", "", volume.mida, "labels", volume.mida, "active_label", rows=3)
        col = row.column(align=True)
        col.operator("mida.grow_label_pick", text="", icon='EYEDROPPER')
        col.operator("mida.import_label_map", text="", icon='IMPORT')
        col.operator("mida.remove_label", text="", icon='REMOVE')
        col.operator("mida.frame_label", text="", icon='ZOOM_SELECTED')
        col.operator("mida.isolate_label", text="", icon='SOLO_ON').label_index = -1
        layout.operator("mida.grow_label_pick", text="Grow Label (click a structure)", icon='EYEDROPPER')
        layout.operator("mida.import_label_map", text="Import Label Map...", icon='IMPORT')
        labels = volume.mida.labels
        if 0 <= volume.mida.active_label < len(labels):
            label = labels[volume.mida.active_label]
            if label.map_value:
                layout.label(text=f"Label {label.map_value} of an imported label map", icon='INFO')
            else:
                layout.label(text=f"Range {label.range_low:g} to {label.range_high:g}", icon='INFO')
            layout.prop(label, "filepath", text="File")
        if not any(modes.of_style(style).draws_labels for style in (volume.mida.outside, volume.mida.inside)):
            layout.operator("mida.labels_in_colours", icon='COLOR')
        row = layout.row(align=True)
        row.operator("mida.extract_mesh", text="Extract Label", icon='MESH_DATA').source = 'LABEL'
        row.operator("mida.extract_mesh", text="Extract Inside", icon='META_BALL').source = 'INSIDE'
        layout.operator("mida.extract_labels", text="Extract Shown Labels", icon='OUTLINER_COLLECTION')


classes = (MIDA_UL_labels, MIDA_PT_labels)

register, unregister = bpy.utils.register_classes_factory(classes)
