"""The add-on preferences, read in one place below the engine: the engine and props.py read them
here (props.py declares the AddonPreferences class that holds them, with these defaults).

Their defaults are the bpy-free numbers the volume cache uses without Blender's add-on system
(volume/bricks.py)."""

import bpy

from .volume.bricks import MEMORY_BUDGET_BYTES, TEXTURE_BYTES_LIMIT

DEFAULT_GPU_MEMORY_MB = MEMORY_BUDGET_BYTES >> 20
DEFAULT_TEXTURE_MB = TEXTURE_BYTES_LIMIT >> 20
DEFAULT_NAVIGATION_FPS = 30


def _preference(name, default, context=None):
    """An add-on preference (its default when the add-on is registered without Blender's add-on system)."""
    addon = (context or bpy.context).preferences.addons.get(__package__)
    return getattr(addon.preferences, name) if addon is not None and addon.preferences else default


def navigation_fps(context=None):
    """The Navigation Frame Rate preference."""
    return _preference("navigation_fps", DEFAULT_NAVIGATION_FPS, context)


def largest_texture_bytes(context=None):
    """The Largest Volume Texture preference in bytes."""
    return int(_preference("texture_mb", DEFAULT_TEXTURE_MB, context)) << 20


def gpu_memory_budget_bytes(context=None):
    """The Volume Memory Budget preference in bytes."""
    return int(_preference("gpu_memory_mb", DEFAULT_GPU_MEMORY_MB, context)) << 20
