"""Labels: grow a region from a seed (restricted to the envelope), keep it as a mask .vdb next to
the scan's, import a segmentation as a label map beside it, extract a label (or the envelope's
inside region) as a mesh. The numerics are in the bpy-free segmentation and volume packages; here
only Blender data in and out.

The labels are `volume.mida.labels` (props.MIDA_Label) and `volume.mida.active_label`."""

import os
import threading

import bpy
import numpy as np
from bpy.props import (BoolProperty, EnumProperty, FloatProperty, FloatVectorProperty, IntProperty,
                       StringProperty)
from bpy_extras.io_utils import ImportHelper

from ..engine import envelope_data, framing, snapshot, volume_cache
from ..paint import geometry, pick
from ..segmentation import envelope_mask, grow as seg_grow, label_io, surface
from ..volume import colour_tables, safe_write, vdb
from ..volume.importers import ReadOptions, ScanImportError
from .click import ClickOnce
from .view_framing import FrameOperator, FramingError
from .volume_ops import VolumeOperator, active_volume

PALETTE = colour_tables.PALETTE


# ---------------------------------------------------------------- inputs and results (plain data)

class LabelError(Exception):
    """One line for the user."""


def _grid_shape_from_metadata(openvdb, path, grid_name):
    try:
        metas = openvdb.readAllGridMetadata(path)
    except Exception as exc:
        raise LabelError(f"cannot read VDB file {path!r}: {exc}") from None
    names = [(m.name, vdb._value_type(m)) for m in metas]
    try:
        name = vdb.choose_grid(names, grid_name)
    except vdb.VolumeLoadError as exc:
        raise LabelError(str(exc)) from None
    meta = next(m for m in metas if m.name == name)
    try:
        lo, hi = meta["file_bbox_min"], meta["file_bbox_max"]
    except (KeyError, TypeError):
        return None
    return tuple(int(b) - int(a) + 1 for a, b in zip(lo, hi))


def volume_data(obj):
    """(cache entry, index_to_world) of a volume object at full resolution; raises LabelError."""
    path = snapshot.volume_file(obj.data)
    if not os.path.isfile(path):
        raise LabelError(f"volume file not found: {path}")
    shape = _grid_shape_from_metadata(volume_cache.bundled_openvdb(), path, obj.data.mida.grid_name)
    if shape is not None:
        try:
            seg_grow.check_size(shape)
        except seg_grow.GrowError as exc:
            raise LabelError(str(exc)) from None
    entry = volume_cache.get(path, obj.data.mida.grid_name)
    if entry.error:
        raise LabelError(entry.error)
    if entry.grid.reduction > 1:
        raise LabelError("the volume is loaded at reduced resolution (it exceeds the memory budget); "
                         "labels need every voxel")
    return entry, np.array(obj.matrix_world, np.float64) @ entry.grid.index_to_object


def style_range(obj):
    style = obj.data.mida.inside
    if not snapshot.ranges_chosen(obj.data):
        entry = volume_cache.get(snapshot.volume_file(obj.data), obj.data.mida.grid_name)
        if not entry.error:
            return tuple(entry.default_range)
    return float(style.range_low), float(style.range_high)


def envelope_restriction(obj, index_to_world, shape):
    """(box, restrict) for a grow inside the volume's envelope (segmentation.envelope_mask), or
    (None, None) without an envelope; raises LabelError for an envelope that reaches no voxel."""
    env = envelope_data.envelope_of(obj)
    elements = envelope_data.family_elements(env, bpy.data.objects) if env is not None else None
    if elements is None or len(elements) == 0:
        return None, None
    threshold = float(env.data.threshold)
    box = envelope_mask.reach_box(elements, index_to_world, shape)
    if box is None or threshold <= 0:
        raise LabelError("the envelope encloses no voxel of the volume")

    def restrict(candidate, box_lo):
        return envelope_mask.restrict(elements, threshold, index_to_world, candidate, box_lo)
    return box, restrict


def prepare_grow(obj, location, low, high, connectivity=6, use_envelope=True):
    """Everything a grow needs, read from Blender data: a function of progress that grows (numpy
    only, so it may run in a thread)."""
    entry, index_to_world = volume_data(obj)
    values = entry.grid.values
    box, restrict = envelope_restriction(obj, index_to_world, values.shape) if use_envelope else (None, None)
    seed = np.linalg.inv(index_to_world) @ np.array([*location, 1.0])

    def run(progress=None):
        try:
            return seg_grow.grow(values, seed[:3], low, high, connectivity, inside_box=box, restrict=restrict,
                                 progress=progress)
        except seg_grow.GrowError as exc:
            raise LabelError(str(exc)) from None
    return run, entry


def commit_label(obj, entry, result, name, color, low, high):
    """Write the mask next to the scan and add the label; returns it. Raises LabelError (and then
    leaves no file and no label)."""
    if result.count == 0:
        raise LabelError("the grown region is empty")
    scan_path = snapshot.volume_file(obj.data)
    metadata = {"mida_label": name, "mida_scan": os.path.basename(scan_path),
                "mida_range": f"{low:g} {high:g}"}
    try:
        written = label_io.write_label(volume_cache.bundled_openvdb(), label_io.label_path(scan_path, name),
                                       result.mask, result.box_lo, result.box_hi, entry.grid.index_to_object,
                                       metadata)
    except (safe_write.WriteError, OSError) as exc:
        raise LabelError(str(exc)) from None
    labels = obj.data.mida.labels
    label = labels.add()
    label.name = name
    label.color = color
    label.filepath = _relative(written)
    label.voxel_count = result.count
    label.range_low, label.range_high = low, high
    obj.data.mida.active_label = len(labels) - 1
    return label


def _relative(path):
    if bpy.data.filepath:
        try:
            return bpy.path.relpath(path)
        except ValueError:      # another drive
            pass
    return path


def label_mask(obj, label, entry):
    path = bpy.path.abspath(label.filepath, library=obj.data.library)
    try:
        return label_io.read_label(volume_cache.bundled_openvdb(), path, entry.grid.shape,
                                   entry.grid.index_to_object, label.map_value)
    except vdb.VolumeLoadError as exc:
        raise LabelError(f"label {label.name!r}: {exc}") from None


def _box(mask):
    occupied = [np.flatnonzero(mask.any(axis=axes)) for axes in ((1, 2), (0, 2), (0, 1))]
    if any(len(o) == 0 for o in occupied):
        return None
    return tuple(int(o[0]) for o in occupied), tuple(int(o[-1]) for o in occupied)


def mesh_geometry(obj, source='LABEL', label_index=-1, surface_source='DATA', smooth_iterations=0):
    """(vertices in the volume's object space, triangles, name, colour) of a label or of the
    envelope's inside region under the inside style; raises LabelError."""
    entry, index_to_world = volume_data(obj)
    values = entry.grid.values
    if source == 'LABEL':
        labels = obj.data.mida.labels
        if not 0 <= label_index < len(labels):
            raise LabelError("no such label")
        label = labels[label_index]
        mask = label_mask(obj, label, entry)
        low, name, color = label.range_low, label.name, tuple(label.color)
        if label.map_value:         # an imported label has no value range: its own boundary is the surface
            surface_source = 'MASK'
    else:
        low, high = style_range(obj)
        box, restrict = envelope_restriction(obj, index_to_world, values.shape)
        if box is None:
            raise LabelError("the volume has no envelope")
        sl = tuple(slice(a, b + 1) for a, b in zip(*box))
        mask = np.zeros(values.shape, bool)
        mask[sl] = restrict((values[sl] >= low) & (values[sl] <= high), np.array(box[0]))
        name, color = "Inside", tuple(obj.data.mida.inside.base_color)
    box = _box(mask)
    if box is None:
        raise LabelError("the region is empty")
    vertices, triangles = surface.extract(volume_cache.bundled_openvdb(), mask, box[0], box[1],
                                          entry.grid.index_to_object, values, low, surface_source)
    if len(triangles) == 0:
        raise LabelError("the region has no surface")
    vertices = surface.taubin_smooth(vertices, triangles, smooth_iterations)
    return vertices, triangles, name, color


def new_mesh_object(context, volume_obj, vertices, triangles, name, color, target_faces=0, collection=None):
    mesh = bpy.data.meshes.new(f"{volume_obj.name}_{name}")
    mesh.vertices.add(len(vertices))
    mesh.vertices.foreach_set("co", np.asarray(vertices, np.float32).ravel())
    mesh.loops.add(triangles.size)
    mesh.loops.foreach_set("vertex_index", np.asarray(triangles, np.int32).ravel())
    mesh.polygons.add(len(triangles))
    mesh.polygons.foreach_set("loop_start", np.arange(0, triangles.size, 3, dtype=np.int32))
    mesh.update()
    mesh.validate()
    material = bpy.data.materials.new(f"{volume_obj.name}_{name}")
    material.diffuse_color = (*color, 1.0)
    if material.node_tree is None and hasattr(material, "use_nodes"):
        material.use_nodes = True
    bsdf = material.node_tree.nodes.get("Principled BSDF") if material.node_tree else None
    if bsdf is not None:
        bsdf.inputs["Base Color"].default_value = (*color, 1.0)
    mesh.materials.append(material)
    obj = bpy.data.objects.new(mesh.name, mesh)
    obj.matrix_world = volume_obj.matrix_world
    if collection is None:
        collection = volume_obj.users_collection[0] if volume_obj.users_collection else context.collection
    collection.objects.link(obj)
    if 0 < target_faces < len(mesh.polygons):
        decimate = obj.modifiers.new("Decimate", 'DECIMATE')
        decimate.ratio = target_faces / len(mesh.polygons)
        depsgraph = context.evaluated_depsgraph_get()
        reduced = bpy.data.meshes.new_from_object(obj.evaluated_get(depsgraph))
        obj.modifiers.remove(decimate)
        obj.data = reduced
        reduced.materials.clear()
        reduced.materials.append(material)
        bpy.data.meshes.remove(mesh)
        reduced.name = obj.name
    return obj


# ---------------------------------------------------------------- operators

def _progress(context):
    wm = context.window_manager

    def update(fraction):
        wm.progress_update(int(100 * fraction))
    return wm, update


class GrowJob:
    """A grow (prepare_grow's run: numpy only, no Blender data) in a thread; cancel() stops it at
    its next progress step. The modal operator polls it; tests drive it directly."""

    def __init__(self, run):
        self.fraction, self.result, self.error = 0.0, None, None
        self._cancel = threading.Event()
        self._thread = threading.Thread(target=self._work, args=(run,), daemon=True)
        self._thread.start()

    def _progress(self, fraction):
        self.fraction = fraction
        if self._cancel.is_set():
            raise seg_grow.Cancelled()

    def _work(self, run):
        try:
            self.result = run(self._progress)
        except (LabelError, seg_grow.Cancelled, MemoryError) as exc:
            self.error = exc

    def cancel(self):
        self._cancel.set()

    def running(self):
        return self._thread.is_alive()

    def wait(self, timeout=None):
        self._thread.join(timeout)
        return not self.running()


CONNECTIVITY_ITEMS = [('6', "6 (faces)", "Voxels sharing a face are connected"),
                      ('26', "26 (faces, edges, corners)", "Voxels sharing a face, an edge or a corner are connected")]


class MIDA_OT_grow_label(VolumeOperator, bpy.types.Operator):
    """Grow a label from a seed: the connected voxels in the value range, inside the envelope"""
    bl_idname = "mida.grow_label"
    bl_label = "Grow Label"

    location: FloatVectorProperty(name="Seed", size=3, subtype='XYZ',
                                  description="World location of the seed (set by clicking)")
    use_style_range: BoolProperty(name="Inside Style's Range", default=True,
                                  description="Grow in the inside style's visible range; off: Low and High")
    range_low: FloatProperty(name="Low", description="Low end of the value range (data units)")
    range_high: FloatProperty(name="High", description="High end of the value range (data units)")
    connectivity: EnumProperty(name="Connectivity", items=CONNECTIVITY_ITEMS, default='6')
    use_envelope: BoolProperty(name="Inside Envelope", default=True,
                               description="Grow only where the envelope encloses (the whole volume without one)")
    label_name: StringProperty(name="Name", default="Label")
    color: FloatVectorProperty(name="Colour", subtype='COLOR', size=3, min=0.0, max=1.0, default=PALETTE[0])

    def _inputs(self, context):
        obj = active_volume(context)
        low, high = style_range(obj) if self.use_style_range else (self.range_low, self.range_high)
        run, entry = prepare_grow(obj, tuple(self.location), low, high, int(self.connectivity), self.use_envelope)
        return obj, run, entry, low, high

    def _finish(self, obj, entry, result, low, high):
        name = self.label_name or "Label"
        label = commit_label(obj, entry, result, name, tuple(self.color), low, high)
        self.report({'INFO'}, f"{label.name}: {label.voxel_count} voxels")
        obj.data.update_tag()

    def execute(self, context):
        wm, update = _progress(context)
        wm.progress_begin(0, 100)
        try:
            obj, run, entry, low, high = self._inputs(context)
            self._finish(obj, entry, run(update), low, high)
        except LabelError as exc:
            self.report({'ERROR'}, str(exc))
            return {'CANCELLED'}
        except MemoryError:
            self.report({'ERROR'}, "not enough memory to grow in this volume")
            return {'CANCELLED'}
        finally:
            wm.progress_end()
        return {'FINISHED'}

    # the UI path: the grow runs in a thread, Esc cancels it at its next progress step
    def invoke(self, context, event):
        if context.window is None:          # background: no event loop to run the modal in
            return self.execute(context)
        try:
            self._obj, run, self._entry, self._low, self._high = self._inputs(context)
        except LabelError as exc:
            self.report({'ERROR'}, str(exc))
            return {'CANCELLED'}
        self._job = GrowJob(run)
        wm = context.window_manager
        wm.progress_begin(0, 100)
        self._timer = wm.event_timer_add(0.1, window=context.window)
        wm.modal_handler_add(self)
        return {'RUNNING_MODAL'}

    def modal(self, context, event):
        wm = context.window_manager
        if event.type == 'ESC':
            self._job.cancel()
        if event.type != 'TIMER':
            return {'RUNNING_MODAL'}
        wm.progress_update(int(100 * self._job.fraction))
        if self._job.running():
            return {'RUNNING_MODAL'}
        wm.event_timer_remove(self._timer)
        wm.progress_end()
        error = self._job.error
        if isinstance(error, seg_grow.Cancelled):
            self.report({'WARNING'}, "grow cancelled")
            return {'CANCELLED'}
        if error is not None:
            self.report({'ERROR'}, "not enough memory to grow in this volume" if isinstance(error, MemoryError)
                        else str(error))
            return {'CANCELLED'}
        try:
            self._finish(self._obj, self._entry, self._job.result, self._low, self._high)
        except LabelError as exc:
            self.report({'ERROR'}, str(exc))
            return {'CANCELLED'}
        return {'FINISHED'}


def seed_in_view(volume_obj, mouse, view, proj, width, height):
    """World point of the visible surface under region pixel `mouse` of a view (world->view `view`,
    projection `proj`, width x height pixels): the Envelope Brush's surface pick, under each region's
    style; None where nothing is visible."""
    try:
        entry, index_to_world = volume_data(volume_obj)
    except LabelError:
        return None
    origin, direction, length = geometry.mouse_ray(mouse[0], mouse[1], np.asarray(view, np.float64),
                                                   np.asarray(proj, np.float64), width, height)
    hit = pick.first_visible(volume_obj, entry.grid.values, index_to_world, origin, direction, length)
    return None if hit is None else tuple(hit)


def pick_seed(context, volume_obj, mouse_x, mouse_y):
    """seed_in_view under window coordinates in the 3D view of context.area."""
    area = context.area
    if area is None or area.type != 'VIEW_3D':
        return None
    region = next((r for r in area.regions if r.type == 'WINDOW'
                   and r.x <= mouse_x < r.x + r.width and r.y <= mouse_y < r.y + r.height), None)
    if region is None:
        return None
    rv3d = area.spaces.active.region_3d
    return seed_in_view(volume_obj, (mouse_x - region.x, mouse_y - region.y), np.array(rv3d.view_matrix),
                        np.array(rv3d.window_matrix), region.width, region.height)


def grow_at(volume_obj, location, connectivity='6', use_envelope=True):
    """mida.grow_label at a world location with the next label's name and colour; in a window the
    threaded grow with progress and cancel (INVOKE_DEFAULT), without one execute()."""
    count = len(volume_obj.data.mida.labels)
    return bpy.ops.mida.grow_label('INVOKE_DEFAULT', location=location, connectivity=connectivity,
                                   use_envelope=use_envelope, label_name=f"Label {count + 1}",
                                   color=PALETTE[count % len(PALETTE)])


class MIDA_OT_grow_label_pick(ClickOnce, VolumeOperator, bpy.types.Operator):
    """Click a structure in the 3D view to grow a label from it (Esc or right-click: cancel)"""
    bl_idname = "mida.grow_label_pick"
    bl_label = "Grow Label (click)"
    bl_options = {'REGISTER'}        # the grow it starts is the undo step

    connectivity: EnumProperty(name="Connectivity", items=CONNECTIVITY_ITEMS, default='6')
    use_envelope: BoolProperty(name="Inside Envelope", default=True)

    def clicked(self, context, event):
        obj = active_volume(context)
        location = pick_seed(context, obj, event.mouse_x, event.mouse_y)
        if location is None:
            self.report({'WARNING'}, "nothing visible under the cursor")
            return {'CANCELLED'}
        grow_at(obj, location, self.connectivity, self.use_envelope)
        return {'FINISHED'}


class MeshOptions:
    """The extract operators' surface, smoothing and decimation (mesh_geometry, new_mesh_object)."""
    surface: EnumProperty(name="Surface", default='DATA', items=[
        ('DATA', "Data", "The data's isosurface at the range's low value, cut to the region (sub-voxel); "
                         "an imported label map's labels always take their mask's"),
        ('MASK', "Mask", "The mask's voxel surface (use smoothing)")])
    smooth_iterations: IntProperty(name="Smoothing", default=0, min=0, max=200,
                                   description="Iterations of volume-preserving (Taubin) smoothing")
    target_faces: IntProperty(name="Target Faces", default=0, min=0,
                              description="Decimate each mesh to about this many faces (0: keep all)")


class MIDA_OT_extract_mesh(MeshOptions, VolumeOperator, bpy.types.Operator):
    """Make a mesh object of a label (or of the envelope's inside region), placed over the volume"""
    bl_idname = "mida.extract_mesh"
    bl_label = "Extract Mesh"

    source: EnumProperty(name="Source", default='LABEL', items=[
        ('LABEL', "Label", "The label at Label Index"),
        ('INSIDE', "Inside Region", "The voxels inside the envelope in the inside style's range")])
    label_index: IntProperty(name="Label Index", default=-1, description="-1: the active label")

    def execute(self, context):
        obj = active_volume(context)
        index = obj.data.mida.active_label if self.label_index < 0 else self.label_index
        try:
            vertices, triangles, name, color = mesh_geometry(obj, self.source, index, self.surface,
                                                             self.smooth_iterations)
        except LabelError as exc:
            self.report({'ERROR'}, str(exc))
            return {'CANCELLED'}
        except MemoryError:
            self.report({'ERROR'}, "not enough memory to extract this region")
            return {'CANCELLED'}
        mesh_obj = new_mesh_object(context, obj, vertices, triangles, name, color, self.target_faces)
        self.report({'INFO'}, f"{mesh_obj.name}: {len(mesh_obj.data.polygons)} faces")
        return {'FINISHED'}


def shown_labels(volume_obj):
    """Indices of the labels the Label Colours mode draws: shown (the eye) and not fully transparent."""
    return [i for i, label in enumerate(volume_obj.data.mida.labels) if label.show and label.opacity > 0.0]


def extract_shown_labels(context, volume_obj, surface_source='DATA', smooth_iterations=0, target_faces=0,
                         progress=None):
    """A mesh object of each shown label (named and coloured as the label, as mida.extract_mesh makes
    one), in a new collection "<volume> Labels" beside the volume. Returns (the collection, its
    objects, why each label left out was: "'name': reason", an empty one or an unreadable file).
    LabelError where no label is shown or none makes a mesh; on any error the objects made so far are
    removed again."""
    indices = shown_labels(volume_obj)
    if not indices:
        raise LabelError("no label is shown (the eye in the list)")
    parent = volume_obj.users_collection[0] if volume_obj.users_collection else context.scene.collection
    collection = bpy.data.collections.new(f"{volume_obj.name} Labels")
    parent.children.link(collection)
    made, left_out = [], []
    try:
        for n, index in enumerate(indices):
            try:
                vertices, triangles, name, color = mesh_geometry(volume_obj, 'LABEL', index, surface_source,
                                                                 smooth_iterations)
            except LabelError as exc:
                why = str(exc)
                label = volume_obj.data.mida.labels[index].name
                left_out.append(why if why.startswith(f"label {label!r}") else f"label {label!r}: {why}")
            else:
                made.append(new_mesh_object(context, volume_obj, vertices, triangles, name, color, target_faces,
                                            collection))
            if progress is not None:
                progress((n + 1) / len(indices))
        if not made:
            raise LabelError(f"no mesh was made: {left_out[0]}{' (and more)' if len(left_out) > 1 else ''}")
    except BaseException:
        for obj in made:
            mesh, materials = obj.data, list(obj.data.materials)
            bpy.data.objects.remove(obj)
            bpy.data.meshes.remove(mesh)
            for material in materials:
                if material is not None and material.users == 0:
                    bpy.data.materials.remove(material)
        bpy.data.collections.remove(collection)
        raise
    return collection, made, left_out


class MIDA_OT_extract_labels(MeshOptions, VolumeOperator, bpy.types.Operator):
    """Make a mesh object of each shown label, named and coloured as the label, in a new collection"""
    bl_idname = "mida.extract_labels"
    bl_label = "Extract Shown Labels"

    def execute(self, context):
        obj = active_volume(context)
        wm, update = _progress(context)
        wm.progress_begin(0, 100)
        try:
            collection, made, left_out = extract_shown_labels(context, obj, self.surface, self.smooth_iterations,
                                                              self.target_faces, update)
        except LabelError as exc:
            self.report({'ERROR'}, str(exc))
            return {'CANCELLED'}
        except MemoryError:
            self.report({'ERROR'}, "not enough memory to extract the labels; nothing was made")
            return {'CANCELLED'}
        finally:
            wm.progress_end()
        if left_out:
            self.report({'WARNING'}, f"{len(left_out)} shown label(s) left out: {'; '.join(left_out[:3])}"
                                     f"{'; ...' if len(left_out) > 3 else ''}")
        faces = sum(len(o.data.polygons) for o in made)
        self.report({'INFO'}, f"{collection.name}: {len(made)} meshes, {faces} faces")
        return {'FINISHED'}


def label_points(obj, label_index):
    """World points whose hull holds a label's voxels (framing.extent_points of its mask); LabelError
    for no such label or an empty one."""
    entry, index_to_world = volume_data(obj)
    labels = obj.data.mida.labels
    if not 0 <= label_index < len(labels):
        raise LabelError("no such label")
    mask = label_mask(obj, labels[label_index], entry)
    points = framing.extent_points(mask, [framing.voxel_bounds(n) for n in mask.shape])
    if points is None:
        raise LabelError(f"label {labels[label_index].name!r} is empty")
    return framing.to_world(index_to_world, points)


class MIDA_OT_frame_label(FrameOperator, bpy.types.Operator):
    """Frame a label (the active one) in the 3D view, or with the scene camera"""
    bl_idname = "mida.frame_label"
    bl_label = "Frame Label"

    label_index: IntProperty(name="Label Index", default=-1, description="-1: the active label")

    @classmethod
    def poll(cls, context):
        return VolumeOperator.poll(context)

    def framed_points(self, context):
        obj = active_volume(context)
        index = obj.data.mida.active_label if self.label_index < 0 else self.label_index
        try:
            return label_points(obj, index)
        except LabelError as exc:
            raise FramingError(str(exc)) from None


class MIDA_OT_remove_label(VolumeOperator, bpy.types.Operator):
    """Remove a label from the volume (and, optionally, its mask file)"""
    bl_idname = "mida.remove_label"
    bl_label = "Remove Label"

    label_index: IntProperty(name="Label Index", default=-1, description="-1: the active label")
    delete_file: BoolProperty(name="Delete File", default=False,
                              description="Also delete the label's .vdb (not undoable)")

    def execute(self, context):
        volume = active_volume(context).data
        labels = volume.mida.labels
        index = volume.mida.active_label if self.label_index < 0 else self.label_index
        if not 0 <= index < len(labels):
            self.report({'ERROR'}, "no such label")
            return {'CANCELLED'}
        shared = any(other.filepath == labels[index].filepath for n, other in enumerate(labels) if n != index)
        if self.delete_file and shared:     # a label map's other labels still read it
            self.report({'WARNING'}, f"kept {labels[index].filepath}: other labels of its label map use it")
        elif self.delete_file:
            path = bpy.path.abspath(labels[index].filepath, library=volume.library)
            try:
                os.remove(path)
            except FileNotFoundError:
                pass
            except OSError as exc:
                self.report({'ERROR'}, f"cannot delete {path}: {exc.strerror}")
                return {'CANCELLED'}
        labels.remove(index)
        volume.mida.active_label = min(volume.mida.active_label, len(labels) - 1)
        volume.update_tag()
        return {'FINISHED'}


def add_map_labels(obj, result):
    """The labels of an imported label map (label_io.LabelMapResult) added to the volume's list;
    returns the first one."""
    labels = obj.data.mida.labels
    first = len(labels)
    path = _relative(result.vdb_path)
    for lb in result.labels:
        label = labels.add()
        label.name = lb.name
        label.color = lb.color
        label.opacity = lb.opacity
        label.filepath = path
        label.map_value = lb.index
        label.voxel_count = min(lb.voxels, 2 ** 31 - 1)
    obj.data.mida.active_label = first
    obj.data.update_tag()
    return labels[first]


def add_label_map_file(obj, path):
    """The labels of a label map .vdb that an import wrote (label_io.import_label_map) added to the
    volume's list, as add_map_labels adds a fresh import's; returns the first. Raises LabelError (one
    line) for a file that is no label map, or whose map does not line up with the volume's voxels."""
    from ..volume.importers import labelmap
    openvdb, (entry, _) = volume_cache.bundled_openvdb(), volume_data(obj)
    try:
        table = label_io.read_table(openvdb, path)
        labels = [labelmap.Label(int(t["index"]), int(t["value"]), str(t["name"]),
                                 tuple(float(c) for c in t["color"][:3]), float(t["opacity"]), int(t["voxels"]))
                  for t in table]
        if any(not 1 <= lb.index <= labelmap.MAX_LABELS or len(lb.color) != 3 for lb in labels):
            raise ValueError("a label number or colour out of range")
        if not labels:
            raise LabelError(f"{os.path.basename(path)} holds no label")
        placed = label_io.read_placed(openvdb, path, entry.grid.shape, entry.grid.index_to_object,
                                      label_io.MAP_GRID_NAME)
    except vdb.VolumeLoadError as exc:
        raise LabelError(str(exc)) from None
    except (KeyError, TypeError, ValueError):
        raise LabelError(f"{os.path.basename(path)}: its label table is damaged") from None
    if placed is None:
        raise LabelError(f"{os.path.basename(path)} covers none of {obj.name}'s voxels")
    return add_map_labels(obj, label_io.LabelMapResult(path, labels, "the map's table", (), ()))


LABEL_MAP_GLOB = "*.nii;*.nii.gz;*.nrrd;*.nhdr;*.mha;*.mhd;*.dcm"


class MIDA_OT_import_label_map(VolumeOperator, bpy.types.Operator, ImportHelper):
    """Import a segmentation (NIfTI, NRRD, Slicer .seg.nrrd, MetaImage, DICOM SEG) as labels of the active volume:
    it must lie on the volume's voxels. Names and colours come from the file, a colour table beside it,
    or the palette"""
    bl_idname = "mida.import_label_map"
    bl_label = "Import Label Map"

    filter_glob: StringProperty(default=LABEL_MAP_GLOB, options={'HIDDEN'})
    color_table: StringProperty(name="Colour Table", subtype='FILE_PATH',
                                description="Name and colour the labels from this table (Slicer .ctbl/.txt, "
                                            "ITK-SNAP label description, FreeSurfer LUT); empty: the file's own "
                                            "(.seg.nrrd) or a table beside it named after it")
    orientation: StringProperty(name="Orientation", default="",
                                description="Override of the file's axes, as given when the scan was imported "
                                            "(docs/importing.md, 'Orientation override')")
    allow_external_files: BoolProperty(name="Allow External Files", default=False,
                                       description="Let a detached header reference files outside its folder")

    def execute(self, context):
        obj = active_volume(context)
        source = bpy.path.abspath(self.filepath)
        scan_path = snapshot.volume_file(obj.data)
        wm = context.window_manager
        wm.progress_begin(0, 100)
        try:
            result = label_io.import_label_map(
                volume_cache.bundled_openvdb(), source, scan_path, label_io.label_map_path(scan_path, source),
                bpy.path.abspath(self.color_table) if self.color_table else None,
                ReadOptions(allow_external_files=self.allow_external_files, orientation=self.orientation),
                obj.data.mida.grid_name, lambda done, total: wm.progress_update(int(100 * done / max(total, 1))))
        except ScanImportError as exc:
            self.report({'ERROR'}, str(exc))
            return {'CANCELLED'}
        except MemoryError:
            self.report({'ERROR'}, f"not enough memory to import {os.path.basename(source)}")
            return {'CANCELLED'}
        finally:
            wm.progress_end()
        add_map_labels(obj, result)
        for warning in result.warnings:
            self.report({'WARNING'}, warning)
        self.report({'INFO'}, f"{len(result.labels)} label{'s' if len(result.labels) != 1 else ''} from "
                              f"{os.path.basename(source)}, named from {result.names_from}, in "
                              f"{os.path.basename(result.vdb_path)}{labels_hint(obj.data)}")
        return {'FINISHED'}


def labels_hint(volume):
    """How to see a volume's labels in their colours where its styles do not draw them yet ('' where
    they do), for the import's report."""
    from .. import modes
    settings = volume.mida
    steps = []
    if settings.region_source != 'LABELS':
        steps.append("Labels > Inside Region: Labels")
    if not modes.of_style(settings.inside).draws_labels:
        steps.append("the inside style's Mode: Label Colours (and Shade)")
    return (f"; to see them in their colours: Labels > Show Labels in Colours (it sets {' and '.join(steps)})"
            if steps else "")


classes = (MIDA_OT_grow_label, MIDA_OT_grow_label_pick, MIDA_OT_extract_mesh, MIDA_OT_extract_labels,
           MIDA_OT_frame_label, MIDA_OT_remove_label,
           MIDA_OT_import_label_map)
register, unregister = bpy.utils.register_classes_factory(classes)
