"""Style presets (CT windows in HU with their mode, colour ramp and shading; MR looks that keep
the range) through Blender's preset system.

Built-in presets ship in the extension's presets/windows/; users add their own
with the + button, which Blender stores in its user presets folder
(scripts/presets/mida_paint/windows). A preset is a small Python file that sets
`bpy.context.mida_style`, the region style the menu was opened for (panels set
it with layout.context_pointer_set); either region's. A built-in preset sets the colour ramp
with style.set_ramp(points); a preset the user saves stores the style's numbers, mode and
shading, not its ramp (a texture is no literal), which it leaves as it is.
"""

import os

import bpy
from bl_operators.presets import AddPresetBase

from . import view_transform

PRESET_SUBDIR = os.path.join("mida_paint", "windows")
BUILTIN_DIR = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "presets", "windows")
DEFAULT_CT_OUTSIDE = "CT Skin"
DEFAULT_CT_INSIDE = "CT Bone"


def preset_dirs():
    """Built-in folder first, then the user's; a user preset of the same name wins."""
    return [BUILTIN_DIR] + [d for d in bpy.utils.preset_paths(PRESET_SUBDIR) if d != BUILTIN_DIR]


def preset_names():
    names = set()
    for folder in preset_dirs():
        if os.path.isdir(folder):
            names.update(os.path.splitext(f)[0] for f in os.listdir(folder) if f.endswith(".py"))
    return sorted(names)


def preset_path(name):
    for folder in reversed(preset_dirs()):
        path = os.path.join(folder, name + ".py")
        if os.path.isfile(path):
            return path
    return None


def apply_window_preset(style, name):
    """Run the preset `name` on a region style; False when there is no such preset."""
    path = preset_path(name)
    if path is None:
        return False
    with bpy.context.temp_override(mida_style=style):
        bpy.utils.execfile(path)
    return True


class MIDA_MT_window_presets(bpy.types.Menu):
    bl_label = "Window Presets"
    preset_subdir = PRESET_SUBDIR
    preset_operator = "script.execute_preset"
    preset_add_operator = "mida.window_preset_add"

    @staticmethod
    def post_cb(context, _filepath):
        """After script.execute_preset ran a preset: the scene's view transform follows its styles
        where MIDA Paint chose it (a preset that lights by the scene's lights wants AgX)."""
        view_transform.follow_styles(context.scene)

    def draw(self, context):
        self.path_menu(preset_dirs(), self.preset_operator, props_default={"menu_idname": self.bl_idname},
                       add_operator=self.preset_add_operator, filter_ext=lambda ext: ext.lower() == ".py")


class MIDA_OT_window_preset_add(AddPresetBase, bpy.types.Operator):
    """Save the region's style (range, mode, colours, shading) as a preset, or remove one"""
    bl_idname = "mida.window_preset_add"
    bl_label = "Add Window Preset"
    preset_menu = "MIDA_MT_window_presets"
    preset_subdir = PRESET_SUBDIR
    preset_defines = ["style = bpy.context.mida_style"]
    preset_values = [f"style.{name}" for name in ("range_low", "range_high", "mode", "base_color", "gamma",
                                                  "opacity", "brightness", "brightness_floor", "iso_value",
                                                  "absorption", "use_ramp", "shade", "light_source", "ambient",
                                                  "diffuse", "specular", "shininess", "gradient_opacity")]


classes = (MIDA_MT_window_presets, MIDA_OT_window_preset_add)
register, unregister = bpy.utils.register_classes_factory(classes)
