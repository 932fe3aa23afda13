"""Slice planes (MPR): add the three orthogonal slices through the 3D cursor, add and remove slices,
show a slice in the Image Editor and click there to place the 3D cursor (and grow a label from it).

The slices are `volume.mida.slices` (props.MIDA_Slice); the geometry is bpy-free (volume/slicing.py),
the drawing is the ray march's (gpu_shaders/slices.glsl)."""

import bpy
import numpy as np
from bpy.props import BoolProperty, FloatProperty

from ..engine import snapshot, volume_cache
from ..volume import slicing
from .click import ClickOnce
from .volume_ops import VolumeOperator, active_volume

IMAGE_SIZE = 512          # pixels of a slice's Image Editor image along its longer side
_IMAGE_VOLUME = "mida_slice_volume"     # an image's custom properties: the volume object and slice it shows
_IMAGE_SLICE = "mida_slice_index"


def loaded_volume(obj):
    """(cache entry, index_to_world) of a volume object; raises slicing.SliceError with one line."""
    entry = volume_cache.get(snapshot.volume_file(obj.data), obj.data.mida.grid_name)
    if entry.error:
        raise slicing.SliceError(entry.error)
    return entry, np.array(obj.matrix_world, np.float64) @ entry.grid.index_to_object


def histogram_window(entry):
    """(level, window) from the volume's histogram range (volume/stats.py default_range)."""
    low, high = entry.default_range
    return 0.5 * (low + high), max(high - low, 1e-6)


def plane_mesh(name, half):
    """A plane mesh of half extents (hx, hy) in its x and y, centred on its origin."""
    hx, hy = half
    mesh = bpy.data.meshes.new(name)
    mesh.from_pydata([(-hx, -hy, 0.0), (hx, -hy, 0.0), (hx, hy, 0.0), (-hx, hy, 0.0)], [], [(0, 1, 2, 3)])
    mesh.update()
    return mesh


def add_slice(volume_obj, obj, level, window, name=None):
    """A new slice entry of the volume placed by obj (or none yet), with the window; returns it."""
    settings = volume_obj.data.mida
    entry = settings.slices.add()
    entry.name = name or (obj.name if obj is not None else "Slice")
    entry.object = obj
    entry.level, entry.window = level, window
    settings.active_slice = len(settings.slices) - 1
    volume_obj.data.update_tag()
    return entry


def add_orthogonal_slices(context, volume_obj, point=None):
    """The axial, coronal and sagittal slices through point (default: the 3D cursor) as plane meshes
    parented to the volume (they follow it; each moves and keyframes on its own), drawn as wires in
    Solid mode. Returns (the new slice entries, a warning or None); raises slicing.SliceError."""
    entry, index_to_world = loaded_volume(volume_obj)
    point = np.asarray(context.scene.cursor.location if point is None else point, np.float64)
    warning = None
    if not slicing.inside_box(index_to_world, entry.grid.shape, point):
        point = (index_to_world @ np.append((np.asarray(entry.grid.shape) - 1) / 2.0, 1.0))[:3]
        warning = "the 3D cursor lies outside the volume: the slices go through its centre"
    level, window = histogram_window(entry)
    collection = volume_obj.users_collection[0] if volume_obj.users_collection else context.scene.collection
    made = []
    from mathutils import Matrix
    for name, matrix_world, half in slicing.orthogonal_slices(volume_obj.matrix_world, index_to_world,
                                                              entry.grid.shape, point):
        label = f"{volume_obj.name} {name}"
        obj = bpy.data.objects.new(label, plane_mesh(label, half))
        obj.display_type = 'WIRE'           # Solid mode shows the outline; the engine draws the slice
        collection.objects.link(obj)
        obj.parent = volume_obj
        obj.matrix_parent_inverse = volume_obj.matrix_world.inverted()
        obj.matrix_world = Matrix(matrix_world.tolist())
        made.append(add_slice(volume_obj, obj, level, window, name))
    return made, warning


def active_slice(volume_obj):
    settings = volume_obj.data.mida
    index = settings.active_slice
    return settings.slices[index] if 0 <= index < len(settings.slices) else None


def slice_image(volume_obj, index, size=IMAGE_SIZE, cursor=None):
    """(pixels (h, w, 4), frame) of a slice's image with the 3D cursor's crosshair: what the sidebar and
    the Image Editor show; raises slicing.SliceError."""
    settings = volume_obj.data.mida
    if not 0 <= index < len(settings.slices):
        raise slicing.SliceError(f"the volume has no slice {index}")
    entry_settings = settings.slices[index]
    if entry_settings.object is None:
        raise slicing.SliceError(f"slice '{entry_settings.name}' has no object")
    frame = snapshot.slice_frame(entry_settings.object)
    if frame is None:
        raise slicing.SliceError(f"slice '{entry_settings.name}' has no area")
    entry, index_to_world = loaded_volume(volume_obj)
    values, inside = slicing.resample(entry.grid.values, index_to_world, frame, slicing.preview_size(frame, size),
                                      entry_settings.interpolation == 'NEAREST')
    half = 0.5 * entry_settings.window
    crosshair = None if cursor is None else slicing.plane_coordinates(frame, cursor)[:2]
    return slicing.preview_pixels(values, inside, entry_settings.level - half, entry_settings.level + half,
                                  crosshair=crosshair), frame


def show_in_image(volume_obj, index, cursor):
    """Write a slice's image into the Image datablock that shows it (made once, marked with the volume
    and slice it shows); returns the image."""
    pixels, _ = slice_image(volume_obj, index, cursor=cursor)
    name = f"MIDA {volume_obj.data.mida.slices[index].name}"
    height, width = pixels.shape[:2]
    image = bpy.data.images.get(name)
    if image is None or tuple(image.size) != (width, height):
        if image is not None:
            bpy.data.images.remove(image)
        image = bpy.data.images.new(name, width, height, alpha=True, float_buffer=True)
    image.pixels.foreach_set(np.ascontiguousarray(pixels, np.float32).ravel())
    image.update()
    image[_IMAGE_VOLUME] = volume_obj.name
    image[_IMAGE_SLICE] = index
    return image


def set_cursor_on_slice(context, volume_obj, index, x, y):
    """Place the 3D cursor at rectangle coordinates (x, y) of a slice; returns the world point, None off
    the rectangle."""
    if abs(x) > 1.0 or abs(y) > 1.0:
        return None
    frame = snapshot.slice_frame(volume_obj.data.mida.slices[index].object)
    point = slicing.point_on_plane(frame, x, y)
    context.scene.cursor.location = tuple(point)
    return point


class MIDA_OT_add_orthogonal_slices(VolumeOperator, bpy.types.Operator):
    """Add the axial, coronal and sagittal slices through the 3D cursor (patient axes), with the window from the histogram"""
    bl_idname = "mida.add_orthogonal_slices"
    bl_label = "Add Orthogonal Slices"

    def execute(self, context):
        try:
            _, warning = add_orthogonal_slices(context, active_volume(context))
        except slicing.SliceError as exc:
            self.report({'ERROR'}, str(exc))
            return {'CANCELLED'}
        if warning:
            self.report({'WARNING'}, warning)
        return {'FINISHED'}


class MIDA_OT_add_slice(VolumeOperator, bpy.types.Operator):
    """Add a slice placed by the selected plane mesh or Empty (or one to choose), with the window from the histogram"""
    bl_idname = "mida.add_slice"
    bl_label = "Add Slice"

    def execute(self, context):
        volume_obj = active_volume(context)
        try:
            entry, _ = loaded_volume(volume_obj)
        except slicing.SliceError as exc:
            self.report({'ERROR'}, str(exc))
            return {'CANCELLED'}
        chosen = next((o for o in context.selected_objects if o.type in {'MESH', 'EMPTY'}), None)
        add_slice(volume_obj, chosen, *histogram_window(entry))
        return {'FINISHED'}


class MIDA_OT_remove_slice(VolumeOperator, bpy.types.Operator):
    """Remove the active slice (its object stays unless Delete Object is on)"""
    bl_idname = "mida.remove_slice"
    bl_label = "Remove Slice"

    delete_object: BoolProperty(name="Delete Object", default=False,
                                description="Delete the slice's object too where nothing else uses it")

    def execute(self, context):
        volume_obj = active_volume(context)
        settings = volume_obj.data.mida
        index = settings.active_slice
        if not 0 <= index < len(settings.slices):
            self.report({'ERROR'}, "no slice is active")
            return {'CANCELLED'}
        obj = settings.slices[index].object
        settings.slices.remove(index)
        settings.active_slice = min(index, len(settings.slices) - 1)
        if self.delete_object and obj is not None and obj.name not in snapshot.slice_objects():
            bpy.data.objects.remove(obj)
        volume_obj.data.update_tag()
        return {'FINISHED'}


class MIDA_OT_slice_to_image(VolumeOperator, bpy.types.Operator):
    """Show the active slice as an image in the Image Editor (click it there with Pick on Slice)"""
    bl_idname = "mida.slice_to_image"
    bl_label = "Show in Image Editor"
    bl_options = {'REGISTER'}

    def execute(self, context):
        volume_obj = active_volume(context)
        try:
            image = show_in_image(volume_obj, volume_obj.data.mida.active_slice, context.scene.cursor.location)
        except slicing.SliceError as exc:
            self.report({'ERROR'}, str(exc))
            return {'CANCELLED'}
        for area in (context.screen.areas if context.screen is not None else ()):
            if area.type == 'IMAGE_EDITOR':
                area.spaces.active.image = image
                break
        else:
            self.report({'INFO'}, f"'{image.name}' is ready: open it in an Image Editor")
        return {'FINISHED'}


def image_slice(image):
    """(volume object, slice index) an image made by show_in_image shows, or None."""
    if image is None or _IMAGE_VOLUME not in image:
        return None
    obj = bpy.data.objects.get(image[_IMAGE_VOLUME])
    index = int(image.get(_IMAGE_SLICE, -1))
    if obj is None or obj.type != 'VOLUME' or not 0 <= index < len(obj.data.mida.slices):
        return None
    return obj, index


class MIDA_OT_slice_pick(ClickOnce, bpy.types.Operator):
    """Click the slice's image in the Image Editor: the 3D cursor goes there (and a label grows from it with Grow)"""
    bl_idname = "mida.slice_pick"
    bl_label = "Pick on Slice"
    bl_options = {'REGISTER', 'UNDO'}
    pick_cursor = 'CROSSHAIR'

    x: FloatProperty(name="X", min=-1.0, max=1.0, description="Across the slice's image, -1 left to 1 right")
    y: FloatProperty(name="Y", min=-1.0, max=1.0, description="Up the slice's image, -1 bottom to 1 top")
    grow: BoolProperty(name="Grow Label", default=False, description="Grow a label from the picked point")

    @classmethod
    def poll(cls, context):
        space = context.space_data
        return space is not None and space.type == 'IMAGE_EDITOR' and image_slice(space.image) is not None

    def execute(self, context):
        volume_obj, index = image_slice(context.space_data.image)
        point = set_cursor_on_slice(context, volume_obj, index, self.x, self.y)
        if point is None:
            self.report({'WARNING'}, "off the slice")
            return {'CANCELLED'}
        try:
            show_in_image(volume_obj, index, point)     # its crosshair moves
        except slicing.SliceError as exc:
            self.report({'ERROR'}, str(exc))
            return {'CANCELLED'}
        if self.grow:
            from .label_ops import grow_at
            context.view_layer.objects.active = volume_obj
            grow_at(volume_obj, tuple(point))
        return {'FINISHED'}

    def clicked(self, context, event):
        """The UI path (ClickOnce's invoke): the click in the image's region gives x and y."""
        region = next((r for r in context.area.regions if r.type == 'WINDOW' and r.x <= event.mouse_x < r.x + r.width
                       and r.y <= event.mouse_y < r.y + r.height), None)
        if region is None:
            return {'CANCELLED'}
        # the Image Editor's view coordinates are the image's, 0 to 1 across it
        u, v = region.view2d.region_to_view(event.mouse_x - region.x, event.mouse_y - region.y)
        self.x, self.y = 2.0 * u - 1.0, 2.0 * v - 1.0
        return self.execute(context)


classes = (MIDA_OT_add_orthogonal_slices, MIDA_OT_add_slice, MIDA_OT_remove_slice, MIDA_OT_slice_to_image,
           MIDA_OT_slice_pick)

register, unregister = bpy.utils.register_classes_factory(classes)
