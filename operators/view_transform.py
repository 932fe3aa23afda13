"""The scene's view transform, chosen by its styles (modes/tone.py) where MIDA Paint chose it.

MIDA Paint sets the view transform of the scenes it builds (the CLI's scene for a .vdb, the
import's --save-blend, examples/demo.py) and records its choice in the scene
(scene[RECORD_KEY]). Afterwards, when a window preset is applied, a volume imported or the
CLI's style options change a style, it follows the styles again only while the scene still has
the transform it recorded: a transform the user chose (in Color Management, or with
`--view-transform NAME`), and a scene MIDA Paint never set (the startup file, a user's .blend),
are left alone.
"""

import bpy

from ..modes import tone

RECORD_KEY = "mida_view_transform"


def scene_styles(scene):
    """The region styles (plain, reference/style.py) of the volumes the scene renders."""
    return [region.to_style() for obj in scene.objects if obj.type == 'VOLUME' and not obj.hide_render
            for region in (obj.data.mida.outside, obj.data.mida.inside)]


def _set(scene, name):
    settings = scene.view_settings
    if settings.view_transform != name:
        settings.view_transform = name
        settings.look = 'None'      # a look belongs to its transform ("AgX - Punchy")


def set_by_styles(scene):
    """Give the scene the transform its styles want and record it as MIDA Paint's choice."""
    name = tone.view_transform(scene_styles(scene))
    _set(scene, name)
    scene[RECORD_KEY] = name
    return name


def follow_styles(scene):
    """set_by_styles where the scene still has the transform MIDA Paint recorded; the scene's
    transform (None where it is the user's)."""
    if scene.get(RECORD_KEY) != scene.view_settings.view_transform:
        return None
    return set_by_styles(scene)


def names(scene):
    """The view transforms the scene's display device offers (Blender lists them only when refused)."""
    import ast
    try:
        scene.view_settings.view_transform = "\x01"
    except TypeError as exc:
        listed = str(exc).rpartition(" not found in ")[2]
        try:
            return tuple(ast.literal_eval(listed))
        except (ValueError, SyntaxError):
            return ()
    return ()


def set_by_user(scene, name):
    """The transform someone asked for by name; MIDA Paint no longer follows the styles on this scene.
    ValueError (a line naming the choices) for a name the display device does not offer."""
    offered = names(scene)
    if name not in offered:
        raise ValueError(f"unknown view transform {name!r} for display {scene.display_settings.display_device!r}"
                         + (f": use auto or one of {', '.join(offered)}" if offered else ""))
    _set(scene, name)
    if RECORD_KEY in scene:
        del scene[RECORD_KEY]
