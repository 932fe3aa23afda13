"""The Envelope Brush's settings, scene.mida.brush (shown in the tool header and the N-panel), and
the one list of its modes."""

import bpy
from bpy.props import BoolProperty, EnumProperty, FloatProperty, FloatVectorProperty, IntProperty, PointerProperty

from ..props import MIDA_SceneSettings
from .geometry import FLAT_HEIGHT, SPACING

MODES = [('FREEHAND', "Free-hand 3D", "Paint on a plane parallel to the screen at the brush depth"),
         ('SURFACE', "Surface 3D", "Paint on the visible surface under the cursor"),
         ('SCREEN', "Screen 2D", "Paint the 2D screen-space envelope"),
         ('GROW', "Grow Label", "Eyedropper: click a structure to grow a label from the visible surface "
          "under the cursor (mida.grow_label)")]
STROKE_MODES = [m for m in MODES if m[0] != 'GROW']     # what a stroke paints (Grow Label adds none)


class MIDA_BrushSettings(bpy.types.PropertyGroup):
    """The Envelope Brush tool's settings (shown in the tool header and the N-panel)."""
    mode: EnumProperty(name="Mode", items=MODES, default='SURFACE')
    grow_connectivity: EnumProperty(
        name="Connectivity", default='6', description="Connectivity of the grown label (Grow Label mode)",
        items=[('6', "6", "Voxels sharing a face are connected"),
               ('26', "26", "Voxels sharing a face, an edge or a corner are connected")])
    grow_use_envelope: BoolProperty(name="Inside Envelope", default=True,
                                    description="Grow only where the envelope encloses (Grow Label mode)")
    radius: IntProperty(name="Radius", description="Radius of the ball one click encloses, in pixels "
                        "(the brush circle)", default=40, min=1, soft_max=500, subtype='PIXEL')
    use_scene_radius: BoolProperty(
        name="Lock Radius", description="Keep the radius in scene units instead of pixels (like sculpt's radius unit)",
        default=False)
    scene_radius: FloatProperty(name="Radius", description="Radius of the ball one click encloses, in scene units",
                                default=0.1, min=1e-5, soft_max=10.0, subtype='DISTANCE')
    negative: BoolProperty(name="Erase", description="Paint negative elements that remove from the envelope",
                           default=False)
    flat: BoolProperty(name="Flat Brush", description="Flattened elements that follow the surface (surface mode)",
                       default=False)
    height: FloatProperty(name="Height", description="Thickness of the flat brush, as a fraction of its radius",
                          default=FLAT_HEIGHT, min=0.01, max=1.0, subtype='FACTOR')
    penetration: FloatProperty(name="Penetration", description="How far below the surface the tip goes",
                               default=0.0, min=0.0, soft_max=1.0, subtype='DISTANCE')
    depth: FloatProperty(name="Depth", description="View depth of the free-hand painting plane (0: just in front "
                         "of the volume)", default=0.0, min=0.0, subtype='DISTANCE')
    spacing: FloatProperty(name="Spacing", description="Distance between the elements of a drag, as a fraction of "
                           "the radius", default=SPACING, min=0.05, max=2.0, subtype='FACTOR')
    color: FloatVectorProperty(name="Brush Color", subtype='COLOR', size=3, min=0.0, max=1.0,
                               default=(1.0, 0.75, 0.2))


def register():
    bpy.utils.register_class(MIDA_BrushSettings)
    # scene.mida.brush: the scene settings (props.py) are registered first, the brush joins them
    MIDA_SceneSettings.brush = PointerProperty(type=MIDA_BrushSettings, name="Envelope Brush")


def unregister():
    del MIDA_SceneSettings.brush
    bpy.utils.unregister_class(MIDA_BrushSettings)
