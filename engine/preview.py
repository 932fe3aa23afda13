"""The preview the engine classifies with: one temporary element (3D) or circle (2D) added to the
envelope on the next frames but never stored in the .blend. The Envelope Brush sets and clears it
(paint/preview.py: the brush tip)."""

from dataclasses import dataclass

import numpy as np

from ..envelope import field


@dataclass
class PreviewElement:
    volume_name: str           # the volume object whose envelope it joins
    elements: field.Elements   # exactly one element, world space


@dataclass
class PreviewCircle:
    location: tuple            # normalised camera-frame coordinates
    radius: float              # falloff radius, in frame heights
    strength: float = field.DEFAULT_STIFFNESS
    negative: bool = False


_element = None
_circle = None

# The preview belongs to the viewport: F12 and background renders leave it out unless this is
# set (tests use it to check the classification through final renders).
include_in_final_renders = False


def set_element(volume_name, location, radius, stiffness=field.DEFAULT_STIFFNESS, kind=field.BALL,
                rotation=(1, 0, 0, 0), size=(1.0, 1.0, 1.0), negative=False, threshold=field.DEFAULT_THRESHOLD):
    """Preview one metaball element at a world location in volume_name's envelope, as large as
    the element that encloses `radius` at the envelope's threshold (what a click would add)."""
    global _element
    element_radius = field.element_radius(radius, threshold, stiffness)
    els = field.make_elements(np.eye(4), [location], [rotation], [element_radius], [stiffness], [kind], [size],
                              [negative])
    _element = PreviewElement(volume_name, els) if len(els) else None


def set_circle(location, radius, strength=field.DEFAULT_STIFFNESS, negative=False):
    global _circle
    _circle = PreviewCircle(tuple(location), float(radius), float(strength), bool(negative))


def clear():
    global _element, _circle
    _element = _circle = None


def element_for(volume_name, final_render=False):
    if final_render and not include_in_final_renders:
        return None
    return _element.elements if _element is not None and _element.volume_name == volume_name else None


def circle(final_render=False):
    if final_render and not include_in_final_renders:
        return None
    return _circle
