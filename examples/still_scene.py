"""What the examples' stills share (examples/cut_still.py, slice_still.py, cut_normals_still.py): their
command line, the add-on loaded from the repository, bench/phantom.py's CT-like phantom as a volume
object, and the render setup (MIDA at a size, a dark World, 4 render samples, the Standard view
transform, a camera looking at a point). Run inside Blender's Python (bpy)."""

import argparse
import os
import sys
import tempfile

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, os.path.join(ROOT, "bench"))
sys.path.insert(0, os.path.join(ROOT, "tools"))


def parse_args(doc, image_name, size):
    """OUT.png (default docs/images/<image_name>) and --size W H of a still's command line."""
    parser = argparse.ArgumentParser(description=doc.splitlines()[0])
    parser.add_argument("out", nargs="?", default=os.path.join(ROOT, "docs", "images", image_name))
    parser.add_argument("--size", nargs=2, type=int, default=size)
    return parser.parse_args()


def load_addon():
    """The repository registered as the add-on (tools/mida_cli.py's loader), on an empty scene."""
    import bpy
    import mida_cli
    mida_cli.load_addon().register()
    bpy.ops.wm.read_homefile(use_empty=True)


def phantom_object(name, n, voxel):
    """bench/phantom.py's n^3 phantom (HU + 1024) written to a temporary .vdb, centred on the origin
    with voxels of edge voxel (metres), as a new volume object linked to the scene."""
    import bpy
    import numpy as np
    import phantom
    from mida_paint.volume import vdb
    bpy.utils.expose_bundled_modules()
    import openvdb
    path = os.path.join(tempfile.mkdtemp(), "phantom.vdb")
    half = n * voxel / 2.0
    vdb.write_dense(openvdb, path, phantom.make_phantom(n).astype(np.float32), (voxel,) * 3, (-half,) * 3)
    volume = bpy.data.volumes.new(name)
    volume.filepath = path
    obj = bpy.data.objects.new(name, volume)
    bpy.context.scene.collection.objects.link(obj)
    return obj


def render_still(scene, out):
    """Render the scene's frame into the PNG out."""
    import bpy
    scene.render.filepath = out
    scene.render.image_settings.file_format = 'PNG'
    bpy.ops.render.render(write_still=True)
    print("wrote", out)


def setup(size, camera_location, target, lens=50.0):
    """The scene's render settings and a new camera at camera_location looking at target; returns the scene."""
    import bpy
    from mathutils import Vector
    scene = bpy.context.scene
    scene.render.engine = 'MIDA'
    scene.render.resolution_x, scene.render.resolution_y = size
    scene.render.resolution_percentage = 100
    scene.render.film_transparent = False
    scene.world = bpy.data.worlds.new("World")
    scene.world.color = (0.02, 0.02, 0.025)
    scene.mida.render_samples = 4
    scene.view_settings.view_transform = 'Standard'
    camera = bpy.data.objects.new("Camera", bpy.data.cameras.new("Camera"))
    scene.collection.objects.link(camera)
    camera.location = camera_location
    camera.rotation_euler = (Vector(target) - camera.location).to_track_quat('-Z', 'Y').to_euler()
    camera.data.lens = lens
    scene.camera = camera
    return scene
