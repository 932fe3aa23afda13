"""The brush-tip preview: what a click would add, shown under the mouse before it is added. The
element (3D) or circle (2D) goes to the engine's preview (engine/preview.py), which classifies
with it on the next frames and never stores it; the tool draws the tip ball and the cursor it
reads here. bpy-free."""

from dataclasses import dataclass

import numpy as np

from ..engine import preview as engine_preview
from ..envelope import field


@dataclass
class Cursor:
    """What the tool draws on screen: the mouse position and the pixel radius of the ball a click
    encloses, and in surface mode where the tip meets the visible surface (footprint centre, normal,
    radius)."""
    mouse: tuple
    radius_px: float
    footprint: tuple = None       # (world centre, world normal, world radius) or None


@dataclass
class TipBall:
    """The ball a click encloses, in the scene (the tool draws three great circles of it)."""
    centre: np.ndarray            # world
    radius: float                 # world


_ball = None
_cursor = None


def show_element(volume_name, location, radius, threshold=field.DEFAULT_THRESHOLD, kind=field.BALL,
                 rotation=(1, 0, 0, 0), size=(1.0, 1.0, 1.0), negative=False):
    """Preview the element a click at a world location would add to volume_name's envelope: the one
    that encloses `radius` at the envelope's threshold."""
    global _ball
    engine_preview.set_element(volume_name, location, radius, kind=kind, rotation=rotation, size=size,
                               negative=negative, threshold=threshold)
    placed = engine_preview.element_for(volume_name) is not None
    _ball = TipBall(np.asarray(location, np.float64), float(radius)) if placed else None


def show_circle(location, radius, negative=False):
    """Preview a 2D envelope circle (normalised camera-frame centre, falloff radius in frame heights)."""
    engine_preview.set_circle(location, radius, negative=negative)


def set_cursor(cursor):
    global _cursor
    _cursor = cursor


def cursor():
    """The Cursor to draw, or None."""
    return _cursor


def tip_ball():
    """The TipBall to draw, or None."""
    return _ball


def clear():
    global _ball, _cursor
    engine_preview.clear()
    _ball = _cursor = None
