"""Labels in the render: isolate one (show it alone, or all again). The shown flags and colours are
the labels' own properties (props.MIDA_Label: show, color, opacity), keyframable and undoable; the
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


classes = (MIDA_OT_isolate_label,)
register, unregister = bpy.utils.register_classes_factory(classes)
