"""Cutters: add and remove the objects that cut the active volume (reference/cutters.py says what they
do; the settings live on the volume object, props.MIDA_Cutter)."""

import bpy
import numpy as np
from bpy.props import EnumProperty, IntProperty, StringProperty

from ..engine import snapshot, volume_cache
from ..reference import cutters
from .volume_ops import VolumeOperator, active_volume

# the Empty a new cutter of each shape is (its display stands for the shape: reference.cutters.shape_of)
EMPTY_DISPLAY = {"PLANE": 'SINGLE_ARROW', "BOX": 'CUBE', "SPHERE": 'SPHERE', "CYLINDER": 'CIRCLE'}


def visible_range(volume, entry):
    """The outside style's range as the renderer draws it (the histogram's until one is chosen)."""
    style = volume.mida.outside
    if snapshot.ranges_chosen(volume):
        return style.range_low, style.range_high
    return tuple(entry.default_range)


def new_cutter_empty(volume_obj, name, shape, size):
    """A new Empty whose display stands for the shape (EMPTY_DISPLAY), in the volume's collections."""
    empty = bpy.data.objects.new(name, None)
    empty.empty_display_type = EMPTY_DISPLAY[shape]
    empty.empty_display_size = size
    for collection in volume_obj.users_collection or (bpy.context.scene.collection,):
        collection.objects.link(empty)
    return empty


def add_cutter(volume_obj, shape="PLANE", target=None):
    """A cutter on the volume object: target (an existing object), or a new Empty of the shape sized to
    the volume's box, in the volume's collections; the grey cap's window is the visible range. Returns
    the entry; raises ValueError with a one-line reason, having changed nothing."""
    if target is not None and (target == volume_obj or target.type in cutters.SHAPELESS):
        raise ValueError(f"{target.name} cannot cut: it has no shape")
    entry_data = volume_cache.get(snapshot.volume_file(volume_obj.data), volume_obj.data.mida.grid_name)
    if entry_data.error:
        raise ValueError(f"{volume_obj.name}: {entry_data.error}")
    if target is None:
        index_to_world = np.array(volume_obj.matrix_world, np.float64) @ entry_data.grid.index_to_object
        matrix, size = cutters.placement(index_to_world, entry_data.grid.shape, shape)
        target = new_cutter_empty(volume_obj, f"{volume_obj.name} {shape.title()} Cutter", shape, size)
        from mathutils import Matrix
        target.matrix_world = Matrix(matrix.tolist())
    cut = volume_obj.mida_cut
    entry = cut.cutters.add()
    entry.object = target
    low, high = visible_range(volume_obj.data, entry_data)
    entry.cap_level, entry.cap_window = 0.5 * (low + high), max(high - low, 1e-6)
    cut.active = len(cut.cutters) - 1
    volume_obj.update_tag()
    return entry


class MIDA_OT_cutter_add(VolumeOperator, bpy.types.Operator):
    """Cut the active volume with a new Empty of the shape, sized to its box (or with an existing object)"""
    bl_idname = "mida.cutter_add"
    bl_label = "Add Cutter"

    shape: EnumProperty(name="Shape", default='PLANE',
                        items=[('PLANE', "Plane", "Hide what lies below a plane (an Empty whose arrow points to "
                                "the side kept)"),
                               ('BOX', "Box", "Hide a box (inverted: keep only the box)"),
                               ('SPHERE', "Sphere", "Hide a sphere"),
                               ('CYLINDER', "Cylinder", "Hide a cylinder along the Empty's Z axis")])
    object_name: StringProperty(name="Object", description="An existing object to cut with instead of a new "
                                "Empty (its shape follows it: reference/cutters.py shape_of)")

    def execute(self, context):
        obj = active_volume(context)
        target = None
        if self.object_name:
            target = bpy.data.objects.get(self.object_name)
            if target is None:
                self.report({'ERROR'}, f"no object named {self.object_name!r}")
                return {'CANCELLED'}
        try:
            add_cutter(obj, self.shape, target)
        except ValueError as exc:
            self.report({'ERROR'}, str(exc))
            return {'CANCELLED'}
        return {'FINISHED'}


class MIDA_OT_cutter_remove(VolumeOperator, bpy.types.Operator):
    """Stop cutting the active volume with the active cutter (its object stays in the scene)"""
    bl_idname = "mida.cutter_remove"
    bl_label = "Remove Cutter"

    index: IntProperty(name="Index", default=-1, description="The cutter to remove (-1: the active one)")

    def execute(self, context):
        obj = active_volume(context)
        cut = obj.mida_cut
        index = cut.active if self.index < 0 else self.index
        if not 0 <= index < len(cut.cutters):
            self.report({'ERROR'}, f"{obj.name} has no cutter {index}")
            return {'CANCELLED'}
        cut.cutters.remove(index)
        cut.active = max(0, min(cut.active, len(cut.cutters) - 1))
        obj.update_tag()
        return {'FINISHED'}


classes = (MIDA_OT_cutter_add, MIDA_OT_cutter_remove)

register, unregister = bpy.utils.register_classes_factory(classes)
