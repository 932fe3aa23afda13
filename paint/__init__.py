"""The Envelope Brush: painting a volume's envelope (thesis 3.3.2, 3.3.7), in one place.

  geometry.py   bpy-free: mouse rays, the painting plane, surface picking and normals, brush sizes,
                stroke spacing, the range eyedropper's range; the brush's defaults
  preview.py    bpy-free: the brush-tip preview (to the engine's preview, engine/preview.py) and
                what the tool draws of it
  pick.py       where the mouse meets the volume under each region's style: the brush tip, the
                range eyedropper's and the Grow Label click's surface point
  props.py      the brush's settings (scene.mida.brush) and the one list of its modes
  operators.py  mida.paint_stroke (explicit arguments, one undo step), the modal mida.paint that only
                gathers mouse input, mida.brush_hover, mida.pick_range
  tool.py       the WorkSpaceTool, its header and N-panel settings, the cursor drawing

register() registers the settings and the operators; ui/ registers the tool and its panel, in the
sidebar's order. Submodules are imported there, not here, so that the bpy-free ones import
without Blender.
"""


def register():
    from . import props, operators
    props.register()
    operators.register()


def unregister():
    from . import props, operators
    operators.unregister()
    props.unregister()
