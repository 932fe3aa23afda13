"""Envelope operators: create the volume's MetaBall envelope, clear it, convert it to a mesh, frame
it, clear the 2D envelope. Painting it is the Envelope Brush's (paint/)."""

import bpy

from ..engine import envelope_data, framing
from ..envelope import field
from .view_framing import FrameOperator, FramingError
from .volume_ops import VolumeOperator, active_volume


def unique_family_name(base):
    """An object name without dots whose family (the part before the dot) no metaball uses yet."""
    base = base.replace(".", "_") or "Envelope"
    taken = {envelope_data.family_name(o.name) for o in bpy.data.objects if o.type == 'META'}
    taken |= {o.name for o in bpy.data.objects}
    name, number = base, 1
    while name in taken:
        number += 1
        name = f"{base}_{number}"
    return name


def active_envelope(context):
    """The active volume's envelope object, or None."""
    obj = active_volume(context)
    return envelope_data.envelope_of(obj) if obj is not None else None


def is_linked(env):
    """True when the envelope (object or MetaBall) comes from a library and cannot be edited."""
    return env.library is not None or env.data.library is not None


def envelope_threshold(volume_obj):
    """The MetaBall threshold the volume's envelope has (or will have when first painted)."""
    env = envelope_data.envelope_of(volume_obj)
    return float(env.data.threshold) if env is not None else field.DEFAULT_THRESHOLD


def ensure_envelope(volume_obj):
    """The volume's envelope MetaBall object, created (parented to the volume) when missing."""
    env = envelope_data.envelope_of(volume_obj)
    if env is not None:
        return env
    name = unique_family_name(f"{volume_obj.name}Envelope")
    mb = bpy.data.metaballs.new(name)
    mb.threshold = field.DEFAULT_THRESHOLD
    # The envelope lives in the volume's object space (it is parented with an identity
    # inverse), so its polygonisation step is set in those units: a 48th of the box.
    corners = [tuple(c) for c in volume_obj.bound_box]
    extent = max(max(c[a] for c in corners) - min(c[a] for c in corners) for a in range(3))
    extent = extent if extent > 0 else 1.0
    mb.resolution = extent / 48.0       # Solid-mode preview fine enough to judge the shape
    # The engine bakes its field from the elements and never draws Blender's mesh of the envelope,
    # which Blender would re-tessellate at render_resolution on every F12 and every animation frame
    # where an element moves (0.3-0.5 s with 200 elements, docs/benchmarks.md): the coarsest
    # setting leaves nothing to tessellate (the viewport and Convert to Mesh use `resolution`).
    mb.render_resolution = mb.bl_rna.properties["render_resolution"].hard_max
    env = bpy.data.objects.new(name, mb)
    env.display_type = 'WIRE'           # see the volume through it in Solid mode
    for collection in volume_obj.users_collection:
        collection.objects.link(env)
    env.matrix_world = volume_obj.matrix_world.copy()   # valid now, before any depsgraph update
    envelope_data.attach(env, volume_obj)
    return env


class MIDA_OT_envelope_add(VolumeOperator, bpy.types.Operator):
    """Create the active volume's envelope: a MetaBall whose elements are the painted strokes"""
    bl_idname = "mida.envelope_add"
    bl_label = "Add Envelope"

    def execute(self, context):
        ensure_envelope(active_volume(context))
        return {'FINISHED'}


class EnvelopeOperator:
    """An undoable operator on the active volume's envelope, available when there is one."""
    bl_options = {'REGISTER', 'UNDO'}

    @classmethod
    def poll(cls, context):
        return active_envelope(context) is not None


class MIDA_OT_envelope_clear(EnvelopeOperator, bpy.types.Operator):
    """Remove every element of the active volume's envelope"""
    bl_idname = "mida.envelope_clear"
    bl_label = "Clear Envelope"

    def execute(self, context):
        env = active_envelope(context)
        if is_linked(env):
            self.report({'ERROR'}, "the envelope is linked from a library and cannot be edited here")
            return {'CANCELLED'}
        env.data.elements.clear()
        env.data.update_tag()
        return {'FINISHED'}


class MIDA_OT_envelope_to_mesh(EnvelopeOperator, bpy.types.Operator):
    """Convert the active volume's envelope to a mesh object (for other renders or 3D printing)"""
    bl_idname = "mida.envelope_to_mesh"
    bl_label = "Convert Envelope to Mesh"

    def execute(self, context):
        env = active_envelope(context)
        depsgraph = context.evaluated_depsgraph_get()
        mesh = bpy.data.meshes.new_from_object(env.evaluated_get(depsgraph))
        if len(mesh.vertices) == 0:
            bpy.data.meshes.remove(mesh)
            self.report({'ERROR'}, "the envelope is empty")
            return {'CANCELLED'}
        obj = bpy.data.objects.new(f"{env.name}Mesh", mesh)
        obj.matrix_world = env.matrix_world
        context.collection.objects.link(obj)
        return {'FINISHED'}


def envelope_points(volume_obj):
    """World points whose hull holds the inside of the volume's envelope (framing.surface_points of the
    elements the renderer uses); FramingError without an inside."""
    env = envelope_data.envelope_of(volume_obj)
    elements = envelope_data.family_elements(env, bpy.data.objects) if env is not None else None
    points = framing.surface_points(elements, float(env.data.threshold)) if elements is not None and len(elements) else None
    if points is None:
        raise FramingError("the envelope encloses nothing")
    return points


class MIDA_OT_frame_envelope(FrameOperator, bpy.types.Operator):
    """Frame the active volume's envelope (what it encloses) in the 3D view, or with the scene camera"""
    bl_idname = "mida.frame_envelope"
    bl_label = "Frame Envelope"

    @classmethod
    def poll(cls, context):
        return active_envelope(context) is not None

    def framed_points(self, context):
        return envelope_points(active_volume(context))


class MIDA_OT_screen_envelope_clear(bpy.types.Operator):
    """Remove every stroke of the scene's 2D screen envelope"""
    bl_idname = "mida.screen_envelope_clear"
    bl_label = "Clear 2D Envelope"
    bl_options = {'REGISTER', 'UNDO'}

    def execute(self, context):
        context.scene.mida.screen_strokes.clear()
        context.scene.update_tag()
        return {'FINISHED'}


classes = (MIDA_OT_envelope_add, MIDA_OT_envelope_clear, MIDA_OT_envelope_to_mesh, MIDA_OT_frame_envelope,
           MIDA_OT_screen_envelope_clear)

register, unregister = bpy.utils.register_classes_factory(classes)
