"""Where the mouse meets the volume, as the renderer draws it: the first sample along a view ray
that the style of its region draws (the registry's modes.visibility, under the envelope's or the
shown labels' inside region), and the brush tip on that surface or on the painting plane. The
brush's surface mode, the range eyedropper (mida.pick_range) and the Grow Label click
(label_ops.seed_in_view) all pick here."""

from dataclasses import dataclass

import bpy
import numpy as np

from .. import modes
from ..engine import envelope_data, framing, snapshot, volume_cache
from ..envelope import field
from ..operators.envelope_ops import envelope_threshold
from . import geometry
from .preview import Cursor


def volume_geometry(volume_obj):
    """(cache entry, index_to_world) of a volume object as the renderer loads it, or (None, None)."""
    entry = volume_cache.get(snapshot.volume_file(volume_obj.data), volume_obj.data.mida.grid_name)
    if entry.error:
        return None, None
    return entry, np.array(volume_obj.matrix_world) @ entry.grid.index_to_object


def visibility_with_envelope(volume_obj, index_to_world):
    """(visible(values, index_positions), outside RegionStyle): which positions show a sample that
    the style of their region draws (the envelope's inside, or the shown labels' where they are the
    inside region, read as the renderer reads them)."""
    settings = volume_obj.data.mida
    outside, inside = settings.outside.to_style(), settings.inside.to_style()
    inside_at = None
    if settings.region_source == 'LABELS':
        entry, _ = volume_geometry(volume_obj)
        paths = snapshot.shown_labels(volume_obj.data)
        region = volume_cache.label_region(entry, paths) if entry is not None and paths else None
        if region is not None and region.mask is not None:
            from ..reference.mida import label_lookup
            inside_at = label_lookup(region.mask)
    else:
        env = envelope_data.envelope_of(volume_obj)
        elements = envelope_data.family_elements(env, bpy.data.objects) if env is not None else None
        if elements is not None and len(elements):
            threshold = envelope_threshold(volume_obj)

            def inside_at(p):
                world = p @ index_to_world[:3, :3].T + index_to_world[:3, 3]
                return field.field(elements, world) > threshold
    visible = geometry.region_visibility(modes.visibility(outside), modes.visibility(inside), inside_at)
    return visible, outside


def first_visible(volume_obj, values, index_to_world, origin, direction, length):
    """World point of the first sample along a world ray that its region's style draws, or None."""
    visible, _ = visibility_with_envelope(volume_obj, index_to_world)
    hit = geometry.surface_pick(values, index_to_world, origin, direction, length, visible)
    return None if hit is None else hit[0]


@dataclass
class Tip:
    """Where a click would paint: the brush tip and what the tool draws for it."""
    location: np.ndarray     # world
    radius: float            # of the ball it encloses, world
    normal: np.ndarray       # world, unit: the surface normal (the view's reverse off the surface)
    cursor: Cursor


def tip_for_view(volume_obj, mouse, brush, view, proj, width, height):
    """The brush tip under region pixel `mouse` of a view (world->view, projection, size), or None
    where the volume cannot be loaded. Surface mode: on the visible surface (below it by the
    brush's penetration), else, and off the surface, on the painting plane."""
    entry, index_to_world = volume_geometry(volume_obj)
    if entry is None:
        return None
    px, py = mouse
    origin, direction, length = geometry.mouse_ray(px, py, view, proj, width, height)
    corners = framing.box_corners(index_to_world, entry.grid.shape)

    def radius_at(depth):
        if brush.use_scene_radius:
            return brush.scene_radius
        return geometry.world_radius(px, py, brush.radius, depth, view, proj, width, height)

    if brush.mode == 'SURFACE':
        visible, outside = visibility_with_envelope(volume_obj, index_to_world)
        hit = geometry.surface_pick(entry.grid.values, index_to_world, origin, direction, length, visible)
        if hit is not None:
            point, _ = hit
            normal = geometry.surface_normal(entry.grid.values, index_to_world, point,
                                             lambda block: block >= outside.low)
            location = point + brush.penetration * direction
            radius = radius_at(geometry.view_depth(location, view))
            normal = normal if normal is not None else -direction
            # depth cue: where the tip sphere cuts the surface (a circle in the tangent plane)
            footprint_r = float(np.sqrt(max(radius ** 2 - brush.penetration ** 2, 0.0)))
            radius_px = geometry.pixel_radius(px, py, radius, geometry.view_depth(location, view),
                                              view, proj, width, height)
            return Tip(location, radius, normal, Cursor(tuple(mouse), radius_px, (point, normal, footprint_r)))
    # free-hand (and surface mode off the volume): the painting plane
    if brush.depth > 0:
        depth = brush.depth
    else:
        nearest = min(geometry.view_depth(c, view) for c in corners)
        depth = geometry.default_depth(corners, view, proj, margin=radius_at(max(nearest, 1e-6)))
    location = geometry.on_painting_plane(px, py, depth, view, proj, width, height)
    radius = radius_at(depth)
    radius_px = geometry.pixel_radius(px, py, radius, depth, view, proj, width, height)
    return Tip(location, radius, -direction, Cursor(tuple(mouse), radius_px))
