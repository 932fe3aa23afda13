"""What a frame needs, read once from the evaluated depsgraph into plain data.

Reading animated properties from the evaluated datablocks is what makes
every style keyframable: the depsgraph has already evaluated the F-curves
for the frame being drawn.
"""

from dataclasses import dataclass, field

import bpy
import numpy as np


@dataclass
class VolumeDraw:
    name: str             # original object name, for messages
    path: str             # absolute path of the .vdb file
    grid_name: str
    object_matrix: np.ndarray
    sample_rate: float
    outside: object       # RegionStyle
    inside: object        # RegionStyle
    ranges_initialized: bool


@dataclass
class Snapshot:
    volumes: list = field(default_factory=list)
    background: tuple = (0.0, 0.0, 0.0)
    transparent: bool = False
    use_jitter: bool = True
    texture_format: str = 'R32F'
    frame: int = 0


def volume_file(volume):
    """Absolute path of the file a (possibly evaluated) Volume datablock reads at this frame."""
    path = volume.filepath
    if volume.is_sequence:
        frame_path = volume.grids.frame_filepath
        if frame_path:
            path = frame_path
    return bpy.path.abspath(path, library=volume.library)


def take(depsgraph, space_view3d=None):
    """Snapshot of the depsgraph; space_view3d restricts to what that viewport shows."""
    scene = depsgraph.scene
    snap = Snapshot()
    world = scene.world
    snap.background = tuple(world.color) if world is not None else (0.0, 0.0, 0.0)
    snap.transparent = scene.render.film_transparent
    snap.use_jitter = scene.mida.use_jitter
    snap.texture_format = scene.mida.texture_format
    snap.frame = scene.frame_current
    for inst in depsgraph.object_instances:
        obj = inst.object
        if obj.type != 'VOLUME':
            continue
        if space_view3d is not None and not obj.original.visible_get(viewport=space_view3d):
            continue
        volume = obj.data
        settings = volume.mida
        snap.volumes.append(VolumeDraw(
            name=obj.original.name,
            path=volume_file(volume),
            grid_name=settings.grid_name,
            object_matrix=np.array(inst.matrix_world, dtype=np.float64),
            sample_rate=settings.sample_rate,
            outside=settings.outside.to_style(),
            inside=settings.inside.to_style(),
            ranges_initialized=settings.ranges_initialized,
        ))
    return snap


def camera_matrices(depsgraph, camera, width, height):
    """View and projection matrices of a camera object for a width x height frame."""
    scene = depsgraph.scene
    cam_eval = camera.evaluated_get(depsgraph)
    proj = cam_eval.calc_matrix_camera(depsgraph, x=width, y=height,
                                       scale_x=scene.render.pixel_aspect_x,
                                       scale_y=scene.render.pixel_aspect_y)
    view = cam_eval.matrix_world.inverted()
    return np.array(view, dtype=np.float64), np.array(proj, dtype=np.float64)
