"""View3D > Sidebar > MIDA > Slices: the active volume's slice planes (MPR), their settings, and each shown
slice as a 2D image with the 3D cursor's crosshair and the scan's value under the cursor. Image Editor >
Sidebar > MIDA: set the cursor or grow a label by clicking a slice's image.

The images are custom previews (ui/histogram_images.py: no datablock, nothing saved), resampled with
volume/slicing.py from the volume the engine already holds (the panel never loads a file), remade only
when the slice, its window or the cursor moved. Blender's panels take no clicks inside an icon (a
template_icon is a picture, and a button reports no position), so picking on a slice happens in the
Image Editor, whose view gives a click's image coordinates."""

import bpy
import numpy as np

from ..volume import slicing
from ..operators import slice_ops
from .histogram_images import _preview, loaded_entry
from .panels import VolumeSubPanel

PREVIEW_SCALE = 7.0          # template_icon scale (UI units) of a slice's image


class MIDA_UL_slices(bpy.types.UIList):
    def draw_item(self, context, layout, data, item, icon, active_data, active_propname, index):
        row = layout.row(align=True)
        row.prop(item, "show", text="", emboss=False, icon='HIDE_OFF' if item.show else 'HIDE_ON')
        row.prop(item, "name", text="", emboss=False)
        row.prop(item, "cut", text="", emboss=False, icon='MOD_BOOLEAN')


def slice_icon(volume_obj, entry, index, cursor):
    """The icon id of a slice's image, remade when the slice, its window or the cursor moved; None where
    the volume is not loaded yet or the slice has no area."""
    loaded = loaded_entry(volume_obj.data)
    obj = entry.object
    if loaded is None or obj is None:
        return None
    from ..engine import snapshot
    frame = snapshot.slice_frame(obj)
    if frame is None:
        return None
    index_to_world = np.array(volume_obj.matrix_world, np.float64) @ loaded.grid.index_to_object
    key = (loaded.key, frame.tobytes(), index_to_world.tobytes(), entry.level, entry.window, entry.interpolation,
           tuple(cursor))

    def make():
        return slice_ops.slice_image(volume_obj, index, slicing.PREVIEW_SIZE, cursor)[0]
    return _preview(f"{volume_obj.name_full}|slice{index}", key, make)


class MIDA_PT_slices(VolumeSubPanel, bpy.types.Panel):
    bl_label = "Slices"
    bl_options = {'DEFAULT_CLOSED'}

    def draw(self, context):
        layout = self.layout
        volume_obj = context.object
        settings = volume_obj.data.mida
        layout.operator("mida.add_orthogonal_slices", text="Add Axial, Coronal, Sagittal", icon='MESH_GRID')
        row = layout.row()
        row.template_list("MIDA_UL_slices", "", settings, "slices", settings, "active_slice", rows=3)
        col = row.column(align=True)
        col.operator("mida.add_slice", text="", icon='ADD')
        col.operator("mida.remove_slice", text="", icon='REMOVE')
        entry = slice_ops.active_slice(volume_obj)
        if entry is not None:
            col = layout.column()
            col.use_property_split = True
            col.prop(entry, "object")
            col.prop(entry, "source")
            sub = col.column(align=True)
            sub.prop(entry, "level")
            sub.prop(entry, "window")
            col.prop(entry, "interpolation")
            col.prop(entry, "opacity")
            col.prop(entry, "cut")
            layout.operator("mida.slice_to_image", icon='IMAGE')
        draw_images(layout, context, volume_obj)


def draw_images(layout, context, volume_obj):
    """Each shown slice's image and the scan's value under the 3D cursor."""
    settings = volume_obj.data.mida
    if not settings.slices:
        return
    loaded = loaded_entry(volume_obj.data)
    if loaded is None:
        layout.label(text="Slice images: shown once the volume is drawn", icon='IMAGE')
        return
    cursor = np.array(context.scene.cursor.location, np.float64)
    index_to_world = np.array(volume_obj.matrix_world, np.float64) @ loaded.grid.index_to_object
    value = slicing.value_at(loaded.grid.values, index_to_world, cursor)
    layout.label(text="3D cursor: outside the volume" if value is None else
                 f"3D cursor: {value:.6g} {settings.units}".rstrip(), icon='PIVOT_CURSOR')
    grid = layout.grid_flow(columns=0, even_columns=True)
    for index, entry in enumerate(settings.slices):
        icon = slice_icon(volume_obj, entry, index, cursor) if entry.show else None
        if icon is not None:
            cell = grid.column()
            cell.label(text=entry.name)
            cell.template_icon(icon_value=icon, scale=PREVIEW_SCALE)


class MIDA_PT_slice_image(bpy.types.Panel):
    """Image Editor > Sidebar > MIDA: pick on a slice's image (made by Show in Image Editor)."""
    bl_space_type = 'IMAGE_EDITOR'
    bl_region_type = 'UI'
    bl_category = "MIDA"
    bl_label = "MIDA Slice"

    @classmethod
    def poll(cls, context):
        return slice_ops.image_slice(context.space_data.image) is not None

    def draw(self, context):
        layout = self.layout
        layout.label(text="Click the image after choosing:")
        layout.operator("mida.slice_pick", text="Set 3D Cursor", icon='PIVOT_CURSOR')
        layout.operator("mida.slice_pick", text="Grow Label Here", icon='EYEDROPPER').grow = True


classes = (MIDA_UL_slices, MIDA_PT_slices, MIDA_PT_slice_image)

register, unregister = bpy.utils.register_classes_factory(classes)
