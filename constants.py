"""Numbers the shaders, the numpy twin (reference/) and the bpy-free numerics share, defined once:
the bottom of the house, importing nothing (the metaball defaults, which the shaders get as
uniforms, live in envelope/field.py).

The GLSL never spells them: every shader gets them as defines (gpu_shaders.constant_defines),
and tests/test_modes.py rejects a literal copy in a GLSL file. bpy-free.
"""

# View depth of a pixel where nothing is drawn (the depth pass's clear value).
FAR_DEPTH = 1.0e10

# Early ray termination: once the accumulated opacity reaches this, the rest of the ray can add
# at most 1 - A < half a display step (1/512).
OPAQUE_ENOUGH = 1.0 - 1.0 / 1024.0

# Bisection steps that refine each envelope surface crossing after the search finds it.
BISECTION_STEPS = 4

# Texels of a style's colour ramp (1D transfer function) lookup texture, over its range.
LUT_SIZE = 256

# The 2D transfer function's lookup texture (value over the range x gradient magnitude): texels
# along each axis; the gradient axis covers 0 .. TF2D_GRADIENT_MAX of the range per voxel.
TF2D_SIZE = 64
TF2D_GRADIENT_MAX = 1.0

# Scene lights the shading reads (MidaFrame.light_*); more are ignored, nearest first is not sorted:
# the first MAX_LIGHTS visible lights in the depsgraph's order.
MAX_LIGHTS = 4

# Gradient-magnitude opacity modulation: a gradient of this fraction of the style's range per voxel
# keeps the full opacity (weaker gradients, the inside of homogeneous tissue, fade).
GRADIENT_FULL_OPACITY = 0.1

# Transparent mesh layers the ray march reads (depth peeling, engine/meshes.py).
PEEL_LAYERS = 3

# 2D envelope strokes the uniform block holds (MidaFrame.strokes).
MAX_SCREEN_STROKES = 64

# The field bake's compute shaders (engine/envelope_gpu.py).
FIELD_GROUP = 4                # local size of the field cell compute shaders
FIELD_TILE = 8                 # texel columns per work group side of the batched field bake
FIELD_CHUNK = 128              # field texels along i that one of its invocations sums privately
FIELD_LIST_WIDTH = 1024        # entries per row of its per-tile element list texture

# A macro cell no style of the pass sees stores -(reach + 1) times this as its max (its empty reach,
# engine/volume_cache.py cells_texture): below any data value, exact in float32 (a power of two).
REACH_UNIT = 2.0 ** 100

# Voxels of a label mask per texel along k (volume/label_bits.py): bits of a float32, exact below 2^24.
LABEL_BITS = 16
# Label numbers (1..LABEL_COUNT, 0 none) per texel along k of a label map drawn in its colours
# (volume/label_bits.py pack_numbers): 8 bits each, the 24 bits a float32 holds exactly.
LABEL_NUMBERS = 3
LABEL_COUNT = 255
# The uniform block's shown flags of the labels, 4 numbers a vec4 (the pick reads them, not the colour table)
LABEL_SHOWN_ROWS = (LABEL_COUNT + 1) // 4

# The cinematic mode's majorants (modes/cinematic.py): the style's largest extinction over each of
# MAJORANT_BINS equal parts of its range, MAJORANT_ROWS vec4s a region in the uniform block; a macro
# cell's majorant is the largest over the parts its [min, max] meets.
MAJORANT_BINS = 32
MAJORANT_ROWS = MAJORANT_BINS // 4

# Shadows and ambient occlusion (modes/shading.py, engine/illumination.py): the illumination volume's
# texels along the volume's longest axis (fewer where the volume has fewer voxels), and the scene
# lights it holds a transmittance for (its other channel is the ambient occlusion; later lights are
# unshadowed).
ILLUMINATION_SIZE = 128
SHADOW_LIGHTS = 3
# The lowest transmittance through one voxel edge that a fully opaque sample leaves (an opacity of 1
# is an infinite extinction; this keeps it finite, below a display step after one voxel).
OPAQUE_TRANSMITTANCE = 1.0 / 1024.0

# Cutters (reference/cutters.py, gpu_shaders/cutters.glsl): the most a volume's pass reads (later ones
# are ignored), the codes of their shapes (a unit shape in the cutter's space) and of what each does.
MAX_CUTTERS = 8
CUTTER_PLANE = 0               # the half-space z < 0
CUTTER_BOX = 1                 # |x|, |y|, |z| <= 1
CUTTER_SPHERE = 2              # x^2 + y^2 + z^2 <= 1
CUTTER_CYLINDER = 3            # x^2 + y^2 <= 1, |z| <= 1
CUT_HIDE = 0                   # hides what lies in it
CUT_UNION = 1                  # the inside region is the envelope's or it
CUT_INTERSECT = 2              # the envelope's and it
CUT_DIFFERENCE = 3             # the envelope's but not it

# Slice planes (MPR: reference/slices.py, gpu_shaders/slices.glsl): the most a volume's pass draws (later
# ones are ignored).
MAX_SLICES = 6

# A sample's or a macro cell's region in the shaders (a cell may straddle the envelope's or labels' boundary)
OUTSIDE, INSIDE, STRADDLE = 0, 1, 2

# What every shader is compiled with (the field bake's sizes are defined where they are used).
SHARED = ("FAR_DEPTH", "OPAQUE_ENOUGH", "BISECTION_STEPS", "PEEL_LAYERS", "MAX_SCREEN_STROKES", "LUT_SIZE",
          "MAX_LIGHTS", "GRADIENT_FULL_OPACITY", "REACH_UNIT", "LABEL_BITS",
          "TF2D_SIZE", "TF2D_GRADIENT_MAX", "MAJORANT_BINS", "MAJORANT_ROWS", "SHADOW_LIGHTS",
          "MAX_CUTTERS", "CUTTER_PLANE", "CUTTER_BOX", "CUTTER_SPHERE", "CUTTER_CYLINDER", "CUT_HIDE", "CUT_UNION",
          "CUT_INTERSECT", "CUT_DIFFERENCE", "MAX_SLICES", "LABEL_NUMBERS", "LABEL_COUNT", "LABEL_SHOWN_ROWS",
          "OPAQUE_TRANSMITTANCE", "OUTSIDE", "INSIDE", "STRADDLE")
