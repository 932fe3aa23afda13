"""Framing what is shown, for the cameras MIDA Paint places and the Frame operators: Blender data
in, engine/framing.py's maths (bpy-free), Blender data out.

- volume_content: the world points whose hull holds what a volume's styles draw (its visible
  macro cells), for the CLI's orbit camera, the import's camera and the fly-throughs.
- record_placement / placed_unchanged: the orbit camera remembers how it was placed, so that a
  render at another aspect can place it again, and never moves a camera a user has moved.
- frame_view / frame_camera: Frame Selected for a set of points, in a 3D view or the scene camera.
"""

import math

import bpy
import numpy as np

from ..engine import frame, framing, snapshot

# Blender's 3D view draws a perspective view with a 36 mm sensor at twice the zoom of a camera
# (BKE_camera_params_from_view3d: CAMERA_PARAM_ZOOM_INIT_PERSP): the frame's longer half side is
# 36 / lens at unit distance, and an orthographic view's is view_distance * 36 / lens.
VIEW_HALF_SENSOR_MM = 36.0
PLACEMENT_KEY = "mida_placement"        # the camera object's record of how MIDA placed it


def drawn_styles(obj, entry):
    """The volume's (outside, inside) RegionStyles as the renderer draws them: the histogram's range
    where none was chosen (engine/frame.py resolve)."""
    styles = [getattr(obj.data.mida, region).to_style() for region in ("outside", "inside")]
    if not snapshot.ranges_chosen(obj.data):
        low, high = entry.default_range
        for style in styles:
            style.low, style.high, style.iso_value = low, high, 0.5 * (low + high)
    return styles


def volume_content(obj, entry, intervals=None):
    """(points, corners, intervals) in world space: points whose hull holds every sample the volume's
    styles can see (the visible macro cells: framing.visible_points) or, where none can, its box's
    corners; the box's corners; the visible intervals framed (those of its styles when None)."""
    index_to_world = np.array(obj.matrix_world, np.float64) @ entry.grid.index_to_object
    corners = framing.box_corners(index_to_world, entry.grid.shape)
    if intervals is None:
        intervals = frame.visible_intervals(drawn_styles(obj, entry))
    intervals = tuple((float(low), float(high)) for low, high in intervals)
    points = framing.visible_points(entry.cells, entry.cell_size, entry.grid.shape, intervals,
                                    entry.grid.values) if intervals else None
    return (corners if points is None else framing.to_world(index_to_world, points)), corners, intervals


# -- the orbit camera's record ----------------------------------------------------------------------

def frame_aspect(scene):
    render = scene.render
    return (render.resolution_x * render.pixel_aspect_x) / max(render.resolution_y * render.pixel_aspect_y, 1e-9)


def record_placement(cam, volume_obj, azimuth, elevation, intervals, aspect):
    """Remember on the camera object how it was placed (the volume, orbit, the visible intervals framed,
    None for its whole box, the frame's aspect, the matrix it was given)."""
    cam[PLACEMENT_KEY] = {
        "volume": volume_obj.name, "azimuth": float(azimuth), "elevation": float(elevation),
        "whole_box": intervals is None,
        "intervals": [float(v) if math.isfinite(v) else (1e300 if v > 0 else -1e300)
                      for interval in (intervals or ()) for v in interval],
        "aspect": float(aspect), "angle": float(cam.data.angle),
        "matrix": [float(v) for row in cam.matrix_world for v in row]}


def placement(cam):
    """The record of a camera MIDA placed and nobody has moved since (not keyframed, the same matrix and
    lens, sensor fit AUTO, its volume still there), as a dict; None for any other camera."""
    record = cam.get(PLACEMENT_KEY) if cam is not None else None
    if record is None or cam.type != 'CAMERA':
        return None
    record = record.to_dict() if hasattr(record, "to_dict") else dict(record)
    anim = cam.animation_data
    if anim is not None and (anim.action is not None or len(anim.drivers)):
        return None
    matrix = np.array([v for row in cam.matrix_world for v in row])
    placed = np.asarray(record.get("matrix", ()), np.float64)
    if placed.shape != (16,) or not np.allclose(matrix, placed, rtol=1e-5, atol=1e-6 * max(np.abs(placed).max(), 1.0)):
        return None
    if cam.data.type != 'PERSP' or cam.data.sensor_fit != 'AUTO' or \
            not math.isclose(cam.data.angle, record.get("angle", -1.0), rel_tol=1e-5):
        return None
    obj = bpy.data.objects.get(record.get("volume", ""))
    if obj is None or obj.type != 'VOLUME':
        return None
    values = [float(v) for v in record.get("intervals", ())]
    record["intervals"] = None if record.get("whole_box") else tuple(zip(values[0::2], values[1::2]))
    record["object"] = obj
    return record


# -- Frame Selected for points -----------------------------------------------------------------------

def view_tangents(lens, width, height):
    """tan of the half-angles (horizontal, vertical) of a 3D view with this lens (mm) and region size."""
    aspect = width / max(height, 1)
    return framing.frame_tangents(math.degrees(2 * math.atan(VIEW_HALF_SENSOR_MM / lens)), aspect)


def frame_view(region_data, lens, width, height, points, margin=1.05):
    """Move a 3D view (RegionView3D; its rotation kept) so that the points fill it, centred: its
    view_location to their middle and view_distance to where they touch the frame (less the margin).
    A camera view leaves the camera, as Blender's View Selected does. Returns (centre, distance)."""
    from mathutils import Vector
    if region_data.view_perspective == 'CAMERA':
        region_data.view_perspective = 'PERSP'
    rotation = np.array(region_data.view_rotation.to_matrix(), np.float64)
    tan_x, tan_y = view_tangents(lens, width, height)
    if region_data.view_perspective == 'ORTHO':
        centre, half_height = framing.fit_ortho(points, rotation, tan_x / tan_y, margin)
        distance = half_height / tan_y
    else:
        centre, distance = framing.fit_view(points, rotation, tan_x, tan_y, margin)
    region_data.view_location = Vector(centre.tolist())
    region_data.view_distance = distance
    return centre, distance


def frame_camera(scene, cam, points, margin=1.05):
    """Move the camera (its rotation kept) so that the points fill its frame, centred; a perspective
    camera moves along its view, an orthographic one changes its scale; its clip range widens where
    the points would fall outside it. Returns the new location."""
    from mathutils import Matrix
    depsgraph = bpy.context.evaluated_depsgraph_get()
    render = scene.render
    proj = np.array(cam.calc_matrix_camera(depsgraph, x=render.resolution_x, y=render.resolution_y,
                                           scale_x=render.pixel_aspect_x, scale_y=render.pixel_aspect_y))
    world = np.array(cam.matrix_world, np.float64)
    scale = np.linalg.norm(world[:3, :3], axis=0)
    rotation = world[:3, :3] / scale
    points = np.asarray(points, np.float64)
    if cam.data.type == 'ORTHO':
        half_x, half_y = 1.0 / proj[0, 0], 1.0 / proj[1, 1]
        centre, half_height = framing.fit_ortho(points, rotation, half_x / half_y, margin)
        cam.data.ortho_scale *= half_height / half_y
        nearest = float(((points - centre) @ rotation[:, 2]).max())      # in front of the eye, past its clip start
        location = centre + rotation[:, 2] * (max(nearest, 0.0) + 1.01 * cam.data.clip_start + 1e-6 * half_height)
    else:
        centre, distance = framing.fit_view(points, rotation, 1.0 / proj[0, 0], 1.0 / proj[1, 1], margin)
        location = centre + rotation[:, 2] * distance
    depths = (location - points) @ rotation[:, 2]
    if depths.max() > cam.data.clip_end:
        cam.data.clip_end = float(depths.max()) * 1.01
    if depths.min() < cam.data.clip_start:
        cam.data.clip_start = max(float(depths.min()) * 0.5, 1e-6)
    world[:3, 3] = location
    cam.matrix_world = Matrix(world.tolist())
    return location


# -- the Frame operators ---------------------------------------------------------------------------

class FramingError(Exception):
    """One line for the user."""


def frame_in_context(context, points, use_camera=False, margin=1.05):
    """Frame the points in the context's 3D view, or with the scene camera (use_camera; undoable, as it
    changes data). Returns 'VIEW' or 'CAMERA'; FramingError (and nothing changed) where neither can."""
    if use_camera:
        cam = context.scene.camera
        if cam is None or cam.type != 'CAMERA':
            raise FramingError("the scene has no camera to move")
        frame_camera(context.scene, cam, points, margin)
        bpy.ops.ed.undo_push(message="Frame with Camera")
        return 'CAMERA'
    region_data = getattr(context, "region_data", None)
    space = getattr(context, "space_data", None)
    region = getattr(context, "region", None)
    if region_data is None or space is None or space.type != 'VIEW_3D' or region is None:
        raise FramingError("no 3D view here: run it from a 3D view, or with Camera on to move the scene camera")
    frame_view(region_data, space.lens, region.width, region.height, points, margin)
    return 'VIEW'


class FrameOperator:
    """Frame Selected for what framed_points(context) returns (world points, FramingError for none):
    the 3D view moves (no data changes, so no undo step), or the scene camera (an undo step)."""
    bl_options = {'REGISTER'}

    use_camera: bpy.props.BoolProperty(
        name="Camera", description="Move the scene camera (keeping its rotation) instead of the 3D view")
    margin: bpy.props.FloatProperty(
        name="Margin", description="Space around it: 1 touches the frame", default=1.05, min=1.0, max=10.0)

    def execute(self, context):
        try:
            frame_in_context(context, self.framed_points(context), self.use_camera, self.margin)
        except FramingError as exc:
            self.report({'ERROR'}, str(exc))
            return {'CANCELLED'}
        return {'FINISHED'}


class MIDA_OT_frame_volume(FrameOperator, bpy.types.Operator):
    """Frame what the active volume's styles show (its visible content, not its whole box)"""
    bl_idname = "mida.frame_volume"
    bl_label = "Frame Visible Content"

    @classmethod
    def poll(cls, context):
        obj = context.object
        return obj is not None and obj.type == 'VOLUME'

    def framed_points(self, context):
        from ..engine import volume_cache
        obj = context.object
        entry = volume_cache.get(snapshot.volume_file(obj.data), obj.data.mida.grid_name)
        if entry.error:
            raise FramingError(f"{obj.name}: {entry.error}")
        return volume_content(obj, entry)[0]


classes = (MIDA_OT_frame_volume,)


def register():
    for cls in classes:
        bpy.utils.register_class(cls)


def unregister():
    for cls in reversed(classes):
        bpy.utils.unregister_class(cls)
