"""Labels in the render: isolate one (show it alone, or all again), and show them in their colours in
one click. The shown flags and colours are the labels' own properties (props.MIDA_Label: show, color, opacity), keyframable and undoable; the
Label Colours mode (modes/labels.py) draws them."""

import bpy
from bpy.props import IntProperty

from .volume_ops import VolumeOperator, active_volume


def isolate(labels, index):
    """Show label `index` alone; where it is already shown alone, show every label again. Returns
    whether it is now isolated."""
    alone = labels[index].show and not any(label.show for i, label in enumerate(labels) if i != index)
    for i, label in enumerate(labels):
        label.show = alone or i == index
    return not alone


class MIDA_OT_isolate_label(VolumeOperator, bpy.types.Operator):
    """Show this label alone (the others hidden); on a label shown alone, show them all again"""
    bl_idname = "mida.isolate_label"
    bl_label = "Isolate Label"

    label_index: IntProperty(name="Label", default=-1, min=-1, description="The label; -1: the active one")

    def execute(self, context):
        volume = active_volume(context).data
        labels = volume.mida.labels
        index = self.label_index if self.label_index >= 0 else volume.mida.active_label
        if index not in range(len(labels)):
            self.report({'ERROR'}, f"no label {index} (the volume has {len(labels)})")
            return {'CANCELLED'}
        message = f"{labels[index].name} alone" if isolate(labels, index) else "every label shown"
        volume.update_tag()
        self.report({'INFO'}, message)
        return {'FINISHED'}


def show_in_colours(volume):
    """The volume's labels as its inside region, drawn by the Label Colours mode, shaded (its light
    source, shadows and the outside style as they were)."""
    settings = volume.mida
    settings.region_source = 'LABELS'
    settings.inside.mode = 'labels'
    settings.inside.shade = True
    volume.update_tag()


class MIDA_OT_labels_in_colours(VolumeOperator, bpy.types.Operator):
    """Draw the labels in their own colours: the labels become the inside region, drawn by the Label
    Colours mode, shaded"""
    bl_idname = "mida.labels_in_colours"
    bl_label = "Show Labels in Colours"

    def execute(self, context):
        volume = active_volume(context).data
        if not len(volume.mida.labels):
            self.report({'ERROR'}, "the volume has no labels (grow one, or import a label map)")
            return {'CANCELLED'}
        show_in_colours(volume)
        self.report({'INFO'}, f"{len(volume.mida.labels)} label(s) in their colours (the inside style: Label "
                              "Colours)")
        return {'FINISHED'}


classes = (MIDA_OT_isolate_label, MIDA_OT_labels_in_colours)
register, unregister = bpy.utils.register_classes_factory(classes)
