"""The view transform a scene's styles want, a question asked of the mode registry. bpy-free.

The engine writes scene-linear colour into the render result and the viewport; Blender's colour
management (the scene's view transform, look and exposure) turns it into display colour, in F12, in
background renders and in the Rendered viewport. Two kinds of style want different transforms:

- Colours the style itself chose (MIDA, MIP, MinIP, DVR and the isosurface unshaded or under the
  headlight, whose ambient + diffuse + specular is about 1): values in [0, 1] that Standard shows as
  they are, the colours the tests compare with the numpy twin.
- Light that has no upper bound: the scene's lights (a sun of strength 3 makes a sample up to 3x its
  colour) and a path tracer's (the World, bounces). Standard clips everything above 1 to white, and
  a CT's skin under a sun loses its shape; AgX, Blender's default for new files, rolls highlights off.
"""

from . import of_style

STANDARD = "Standard"      # exact: display = sRGB(scene linear), clipped at 1
TONE_MAPPED = "AgX"        # highlights roll off instead of clipping


def wants_tone_mapping(style):
    """Whether a style (reference/style.py's RegionStyle) draws light without an upper bound: its mode
    traces rays (Mode.traces_ray), or shades by the scene's lights. A style that draws nothing (an
    empty range, Hidden) wants nothing."""
    mode = of_style(style)
    if not mode.visible_intervals(style):
        return False
    if mode.traces_ray:
        return True
    return mode.shading is not None and mode.shading.shaded(style) and style.light_source == "SCENE"


def view_transform(styles):
    """The view transform for a scene drawing these styles: TONE_MAPPED where any one of them draws
    unbounded light (its highlights would clip; AgX shifts the others' colours a little, clipping
    would lose shape), otherwise STANDARD, so that unlit colours stay exact."""
    return TONE_MAPPED if any(wants_tone_mapping(s) for s in styles) else STANDARD
