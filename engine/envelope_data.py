"""The volume's envelope in Blender data, and its elements as envelope.field.Elements.

A volume object's envelope is its child MetaBall object whose MetaBall data is marked
`mida_envelope`. Nothing holds a pointer to it: Blender 5.0 does not clear an ID pointer
stored on Volume (or other object) data when the pointed-to object or MetaBall is removed,
and the next depsgraph update then reads freed memory and crashes. The parent link and the
marker are Blender's own data, cleared or removed with the objects, so removing, deleting or
undoing the envelope at worst leaves the volume without one.
"""

import bpy
import numpy as np

from ..envelope import field


def family_name(name):
    """Blender merges metaball objects whose names share the part before the first dot."""
    return name.split(".", 1)[0]


def is_envelope(obj):
    """True for a MetaBall object whose data carries the envelope marker."""
    return obj.type == 'META' and obj.data is not None and obj.data.mida_envelope


def envelope_of(volume_obj):
    """The volume object's envelope MetaBall object, or None.

    Several marked children (a duplicated envelope) are one metaball family when their names
    share it; the family's basis (the first name) stands for them."""
    volume_obj = volume_obj.original
    children = sorted((c for c in volume_obj.children if is_envelope(c)), key=lambda c: c.name)
    return children[0] if children else None


def attach(env, volume_obj):
    """Make the MetaBall object `env` the volume's envelope (mark it, parent it keeping its world
    transform); raises ValueError for linked data, which cannot be edited here."""
    if env.library is not None or env.data.library is not None:
        raise ValueError(f"{env.name} is linked from a library and cannot become an envelope here")
    env.data.mida_envelope = True
    if env.parent != volume_obj:
        world = env.matrix_world.copy()
        env.parent = volume_obj
        env.matrix_parent_inverse.identity()      # the envelope lives in the volume's space
        env.matrix_world = world


def detach(env):
    """Stop using `env` as an envelope; the object stays as it is."""
    env.data.mida_envelope = False


def users_of(volume):
    """The objects that show a Volume datablock."""
    return [o for o in bpy.data.objects if o.type == 'VOLUME' and o.data == volume]


OLD_POINTER = "envelope"     # volume.mida.envelope, an Object PointerProperty until issue 9


def adopt_old_pointers():
    """Files saved with the old volume.mida.envelope pointer: mark and parent the envelope it
    names, then delete the raw pointer (left in the file, it still crashes on removal).

    A volume linked from a library brings the pointer back from the library at every load: it is
    deleted in memory (the library file is not written), and the envelope it named is marked in
    memory where it already is the volume object's child (linked objects cannot be re-parented
    here), so the volume renders with it as a local file does."""
    for volume in bpy.data.volumes:
        settings = volume.mida
        if OLD_POINTER not in settings.keys():
            continue
        env = settings.get(OLD_POINTER)
        del settings[OLD_POINTER]
        owners = users_of(volume)
        if isinstance(env, bpy.types.Object) and env.type == 'META' and env.data is not None and owners:
            if volume.library is not None or env.library is not None or env.data.library is not None:
                if env.parent in owners:
                    env.data.mida_envelope = True
            else:
                attach(env, env.parent if env.parent in owners else owners[0])
        volume.update_tag()


def elements_of(obj):
    """World-space elements of one metaball object (evaluated or original); empty when it has none."""
    mb = obj.data
    if mb is None:
        return field.Elements.empty()
    elems = mb.elements
    n = len(elems)
    if n == 0:
        return field.Elements.empty()

    def get(name, width, dtype=np.float32):
        out = np.zeros(n * width, dtype)
        elems.foreach_get(name, out)
        return out.reshape(n, width) if width > 1 else out

    size = np.stack([get("size_x", 1), get("size_y", 1), get("size_z", 1)], axis=1)
    return field.make_elements(np.array(obj.matrix_world), get("co", 3), get("rotation", 4), get("radius", 1),
                               get("stiffness", 1), get("type", 1, np.int32), size,
                               get("use_negative", 1, bool), get("hide", 1, bool))


def family_elements(envelope, candidates):
    """Elements of the envelope and of every metaball in candidates that Blender merges with it."""
    base = family_name(envelope.name)
    parts = [elements_of(envelope)]
    for obj in candidates:
        if obj.type == 'META' and obj.name != envelope.name and family_name(obj.name) == base:
            parts.append(elements_of(obj))
    return field.concatenate(parts)
