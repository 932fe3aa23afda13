"""Scene meshes composited with the volumes: opaque ones stop the rays, semi-transparent
ones (viewport display alpha < 1) are depth-peeled into layers that the ray march
blends in front-to-back order (thesis 3.3.5).

Holdouts (Blender's Object.is_holdout, a view layer's collection marked Holdout, or every mesh
where the view layer's MIDA settings say so) stop the rays like opaque meshes but are not drawn:
they leave alpha 0, for compositing the volume over an EEVEE or Cycles render of the meshes."""

from dataclasses import dataclass

import numpy as np

from .. import gpu_shaders

PEEL_LAYERS = gpu_shaders.PEEL_LAYERS   # semi-transparent layers per pixel
SKIPPED_DISPLAY = {'WIRE', 'BOUNDS'}


@dataclass
class MeshDraw:
    name: str
    positions: np.ndarray   # (3 t, 3) world-space triangle corners
    normals: np.ndarray     # (3 t, 3) world-space corner normals
    color: tuple            # viewport display colour RGBA (alpha < 1: semi-transparent)
    holdout: bool = False   # stops the rays, not drawn (opaque whatever its alpha)
    casts_shadow: bool = True   # Object > Visibility > Ray Visibility > Shadow (the volume's shadows, the path tracer)

    @property
    def opaque(self):
        return self.holdout or self.color[3] >= 1.0


def display_color(obj):
    for slot in obj.material_slots:
        if slot.material is not None:
            return tuple(slot.material.diffuse_color)
    return (0.8, 0.8, 0.8, 1.0)


def mesh_of(obj, matrix_world):
    """Triangles of an evaluated mesh object in world space, with corner normals."""
    mesh = obj.data
    mesh.calc_loop_triangles()
    tris = len(mesh.loop_triangles)
    if tris == 0:
        return None
    vert_index = np.empty(tris * 3, np.int32)
    mesh.loop_triangles.foreach_get("vertices", vert_index)
    loop_index = np.empty(tris * 3, np.int32)
    mesh.loop_triangles.foreach_get("loops", loop_index)
    co = np.empty(len(mesh.vertices) * 3, np.float32)
    mesh.vertices.foreach_get("co", co)
    normals = np.empty(len(mesh.loops) * 3, np.float32)
    mesh.corner_normals.foreach_get("vector", normals)
    m = np.asarray(matrix_world, np.float64)
    pos = co.reshape(-1, 3)[vert_index] @ m[:3, :3].T + m[:3, 3]
    normal_matrix = np.linalg.inv(m[:3, :3]).T
    nor = normals.reshape(-1, 3)[loop_index] @ normal_matrix.T
    return pos.astype(np.float32), nor.astype(np.float32)


def holdout_objects(view_layer):
    """session_uid of the objects in the view layer's collections marked Holdout (nested ones too):
    names can repeat across linked libraries."""
    names = set()

    def walk(layer_collection, held):
        held = held or layer_collection.holdout
        if held:
            names.update(o.session_uid for o in layer_collection.collection.all_objects)
            return
        for child in layer_collection.children:
            walk(child, held)

    walk(view_layer.layer_collection, False)
    return names


def collect(depsgraph, space_view3d=None):
    """Visible mesh objects of the depsgraph as world-space triangles."""
    view_layer = depsgraph.view_layer
    settings = getattr(view_layer, "mida", None)
    all_holdouts = bool(settings is not None and settings.meshes_as_holdouts)
    held = holdout_objects(view_layer)
    out = []
    for inst in depsgraph.object_instances:
        obj = inst.object
        if obj.type != 'MESH' or obj.display_type in SKIPPED_DISPLAY:
            continue
        if space_view3d is not None and not obj.original.visible_get(viewport=space_view3d):
            continue
        tri = mesh_of(obj, inst.matrix_world)
        if tri is not None:
            original = obj.original
            holdout = all_holdouts or original.is_holdout or original.session_uid in held
            out.append(MeshDraw(original.name, tri[0], tri[1], display_color(original), holdout,
                                bool(getattr(original, "visible_shadow", True))))
    return out


@dataclass
class MeshLayers:
    """GPU textures of a rect: the opaque meshes and up to PEEL_LAYERS transparent layers."""
    opaque_color: object
    opaque_depth: object      # R32F window depth, 1 where no opaque mesh
    layer_colors: list
    layer_depths: list        # R32F window depth, 1 where the layer is empty
    count: int                # transparent layers drawn


def _eye(view):
    cam_to_world = np.linalg.inv(view)
    return cam_to_world[:3, 3], cam_to_world[:3, 2]


def rasterize(meshes, view, proj, is_ortho, full_size, rect):
    """Draw the meshes of the frame rect; None when there are none."""
    if not meshes:
        return None
    import gpu
    from gpu_extras.batch import batch_for_shader
    x, y, w, h = rect
    view_proj = (proj @ view).T.ravel().tolist()      # column-major
    eye_pos, eye_back = _eye(view)
    eye = (*eye_back, 0.0) if is_ortho else (*eye_pos, 1.0)

    def targets():
        color = gpu.types.GPUTexture((w, h), format='RGBA32F')
        depth_out = gpu.types.GPUTexture((w, h), format='R32F')
        depth = gpu.types.GPUTexture((w, h), format='DEPTH_COMPONENT32F')
        color.clear(format='FLOAT', value=(0.0, 0.0, 0.0, 0.0))
        depth_out.clear(format='FLOAT', value=(1.0,))
        return color, depth_out, depth

    def draw(shader, subset, color_tex, depth_out, depth_tex, samplers=()):
        framebuffer = gpu.types.GPUFrameBuffer(color_slots=(color_tex, depth_out), depth_slot=depth_tex)
        with framebuffer.bind():
            framebuffer.clear(depth=1.0)
            gpu.state.viewport_set(-x, -y, full_size[0], full_size[1])
            gpu.state.depth_test_set('LESS')
            gpu.state.depth_mask_set(True)
            gpu.state.blend_set('NONE')
            gpu.state.face_culling_set('NONE')
            shader.bind()
            for name, tex in samplers:
                shader.uniform_sampler(name, tex)
            shader.uniform_float("view_proj", view_proj)
            shader.uniform_float("eye", eye)
            for mesh in subset:
                if mesh.holdout:     # depth only: the shader's premultiplied output is (0, 0, 0, 0)
                    shader.uniform_float("color", (0.0, 0.0, 0.0, 0.0))
                else:
                    shader.uniform_float("color", (*mesh.color[:3], 1.0 if shader is opaque_shader else mesh.color[3]))
                batch = batch_for_shader(shader, 'TRIS', {"pos": mesh.positions, "nor": mesh.normals})
                batch.draw(shader)
            gpu.state.depth_test_set('NONE')
            gpu.state.depth_mask_set(False)

    opaque_shader = gpu_shaders.get("mesh_opaque")
    peel_shader = gpu_shaders.get("mesh_peel")
    opaque = [m for m in meshes if m.opaque]
    clear = [m for m in meshes if not m.opaque]
    opaque_color, opaque_depth, depth = targets()
    if opaque:
        draw(opaque_shader, opaque, opaque_color, opaque_depth, depth)
    layer_colors, layer_depths = [], []
    previous = None
    for _ in range(PEEL_LAYERS if clear else 0):
        color, depth_out, depth = targets()
        if previous is None:
            previous = gpu.types.GPUTexture((w, h), format='R32F')
            previous.clear(format='FLOAT', value=(0.0,))
        draw(peel_shader, clear, color, depth_out, depth,
             (("prev_layer_depth", previous), ("opaque_depth", opaque_depth)))
        layer_colors.append(color)
        layer_depths.append(depth_out)
        previous = depth_out
    return MeshLayers(opaque_color, opaque_depth, layer_colors, layer_depths, len(layer_colors))
