"""Reads envelope metaballs from Blender data into envelope.field.Elements."""

import numpy as np

from ..envelope import field


def family_name(name):
    """Blender merges metaball objects whose names share the part before the first dot."""
    return name.split(".", 1)[0]


def elements_of(obj):
    """World-space elements of one metaball object (evaluated or original); empty when it has none."""
    mb = obj.data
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
