"""Thin Blender operators; the work is in bpy-free modules and in execute()."""

from . import (volume_ops, envelope_ops, window_presets, import_ops, cli, flythrough_ops, label_ops, composite_ops,
               view_framing, slice_ops, label_display_ops, cutter_ops)

_modules = (volume_ops, envelope_ops, window_presets, import_ops, cli, flythrough_ops, label_ops, composite_ops,
            view_framing, slice_ops, label_display_ops, cutter_ops)

def register():
    for module in _modules:
        module.register()


def unregister():
    for module in reversed(_modules):
        module.unregister()
