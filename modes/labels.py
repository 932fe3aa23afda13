"""Label colours: the volume's labels (an imported label map's, grown ones) drawn each in its own colour
and opacity (the label list's), with smooth boundaries, shaded by the gradient of the label's
indicator. The registry entry. GLSL: gpu_shaders/modes/labels.glsl; numpy twin:
reference/modes/labels.py; the label map: segmentation/label_map.py."""

import math

import numpy as np

from . import Mode
from ..constants import LUT_SIZE
from .shading import Extinction, Shading

# A sample more than this many steps after the ray's last sample of the mode follows a gap (skipped
# cells, the other region): the label there is entered afresh (its surface drawn, as at a cut).
GAP_STEPS = 1.5
# The normal's central differences reach this many voxels either side (reference/labels.py label_gradient):
# one voxel shows the voxels' facets on a ball (a mask's interpolated indicator is flat between its
# corners), two smooth them (docs/images/label_colours.png).
GRADIENT_REACH = 2.0


def pack(style, data_range):
    return {"range": [GAP_STEPS, GRADIENT_REACH, 0.0, 0.0], "color": [0.0, 0.0, 0.0, 0.0]}


def visible_intervals(style):
    """Any value may lie in a label: the frame's macro cells for this mode are those near a shown label
    (Mode.draws_labels), not these."""
    return [(-math.inf, math.inf)]


def draw(layout, style):
    layout.label(text="Colours and opacities: the Labels list", icon='INFO')


def extinction(style, voxel_edge):
    """The label map's medium: what a shown label absorbs of a light, its opacity over a voxel edge (the
    surface it draws), read by the illumination volume from the map (engine/illumination.py)."""
    return Extinction(np.zeros((1, LUT_SIZE), np.float32), 0.0, 0.0, labels=True)


def features(style):
    return {"WITH_LABEL_COLOURS"}


MODE = Mode(name="labels", label="Label Colours", description="The volume's shown labels, each in its colour and "
            "opacity from the label list: a surface where the ray enters a label, with smooth boundaries",
            properties=(), pack=pack, visible_intervals=visible_intervals, draw=draw, features=features,
            shading=Shading(gradient_opacity=False), draws_labels=True,
            defers_colour=True, extinction=extinction)
