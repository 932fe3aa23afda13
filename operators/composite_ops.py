"""Compositing the MIDA volume over an EEVEE or Cycles render of the illustration's meshes.

setup_composite(scene) turns a MIDA scene into a two-scene shot:
- "<scene> Meshes", a scene that shares the scene's objects (the same datablocks: editing a mesh,
  a material or the camera changes both), camera, world and output settings, rendered by EEVEE or
  Cycles with the meshes' own materials and lights; volumes and envelopes are not linked to it.
- the scene itself keeps the MIDA engine, renders its meshes as holdouts (ViewLayer.mida.
  meshes_as_holdouts: they stop the rays but leave alpha 0) on a transparent film, and its
  compositor lays the MIDA layer over the meshes' layer with Alpha Over (premultiplied).

For opaque meshes the composite is exactly what MIDA alone renders, C + (1 - A) * mesh, with the
mesh's engine shading in place of MIDA's headlight; semi-transparent meshes are holdouts too (the
volume behind them is cut off), so they are not exact.

denoise=True puts Blender's Denoise node (OpenImageDenoise, in every Blender build) on the MIDA
layer, guided by its Denoising Albedo and Denoising Normal passes (engine/passes.py; switched on):
a path-traced (Cinematic) render of few samples, cleaned. meshes=False leaves the meshes scene out:
the tree is the MIDA layer through the Denoise node alone.
"""

import bpy
from bpy.props import BoolProperty, EnumProperty, IntProperty

MESH_SCENE_KEY = "mida_mesh_scene"     # ID property of the MIDA scene: its meshes scene
TREE_NAME = "MIDA Composite"
DENOISE_NODE = "Denoise Volume"
ENGINES = (('BLENDER_EEVEE', "EEVEE", "Render the meshes with EEVEE"),
           ('CYCLES', "Cycles", "Render the meshes with Cycles"))
SKIPPED_TYPES = {'VOLUME', 'META'}     # drawn by MIDA, not by the meshes' engine


class CompositeError(Exception):
    pass


def engine_available(scene, engine):
    """Whether the render engine is registered: the engine enum's static items list only some of
    them, so try it on the scene and put the scene's own back."""
    current = scene.render.engine
    try:
        scene.render.engine = engine
    except TypeError:
        return False
    scene.render.engine = current
    return True


def _copy_output_settings(source, target):
    render, out = source.render, target.render
    for name in ("resolution_x", "resolution_y", "resolution_percentage", "pixel_aspect_x", "pixel_aspect_y",
                 "fps", "fps_base", "film_transparent", "use_border", "border_min_x", "border_min_y",
                 "border_max_x", "border_max_y"):
        setattr(out, name, getattr(render, name))
    target.frame_start, target.frame_end, target.frame_step = source.frame_start, source.frame_end, source.frame_step
    for name in ("view_transform", "look", "exposure", "gamma"):
        setattr(target.view_settings, name, getattr(source.view_settings, name))
    target.display_settings.display_device = source.display_settings.display_device


def _mesh_scene(scene):
    existing = scene.get(MESH_SCENE_KEY)
    if isinstance(existing, bpy.types.Scene) and existing.name in bpy.data.scenes:
        return existing
    mesh_scene = bpy.data.scenes.new(f"{scene.name} Meshes")
    scene[MESH_SCENE_KEY] = mesh_scene
    return mesh_scene


def _link_objects(scene, mesh_scene):
    """Every object of the scene but the volumes and envelopes, linked (shared) to the meshes scene."""
    linked = set(mesh_scene.collection.all_objects)
    for obj in scene.collection.all_objects:
        if obj.type not in SKIPPED_TYPES and obj not in linked:
            mesh_scene.collection.objects.link(obj)


def _build_tree(scene, mesh_scene, denoise=False):
    """The compositor tree: the MIDA layer (through the Denoise node with denoise) over the meshes
    scene's layer, or alone where mesh_scene is None."""
    tree = scene.compositing_node_group
    if tree is None or tree.name != TREE_NAME and tree.users > 1:
        tree = bpy.data.node_groups.new(TREE_NAME, "CompositorNodeTree")
        scene.compositing_node_group = tree
    tree.nodes.clear()
    if not any(item.in_out == 'OUTPUT' for item in tree.interface.items_tree):
        tree.interface.new_socket("Image", in_out='OUTPUT', socket_type='NodeSocketColor')
    volume = tree.nodes.new("CompositorNodeRLayers")
    volume.name = volume.label = "MIDA Volume"
    volume.scene = scene
    volume.layer = bpy.context.view_layer.name if bpy.context.scene == scene else scene.view_layers[0].name
    volume.location = (-600, -200)
    output = tree.nodes.new("NodeGroupOutput")
    output.location = (250, 0)
    image = volume.outputs["Image"]
    if denoise:
        image = _denoise_node(tree, volume).outputs["Image"]
    if mesh_scene is None:
        tree.links.new(image, output.inputs[0])
        return tree
    meshes = tree.nodes.new("CompositorNodeRLayers")
    meshes.name = meshes.label = "Meshes"
    meshes.scene = mesh_scene
    meshes.layer = mesh_scene.view_layers[0].name
    meshes.location = (-400, 250)
    over = tree.nodes.new("CompositorNodeAlphaOver")
    over.name = over.label = "Volume over Meshes"
    over.inputs["Straight Alpha"].default_value = False      # MIDA's colour is premultiplied
    over.location = (0, 0)
    tree.links.new(meshes.outputs["Image"], over.inputs["Background"])
    tree.links.new(image, over.inputs["Foreground"])
    tree.links.new(over.outputs["Image"], output.inputs[0])
    return tree


def _denoise_node(tree, volume):
    """Blender's Denoise node on the MIDA layer, its albedo and normal from the denoising passes.
    Its defaults suit them: HDR (scene-linear colour), the Accurate prefilter (the passes of few
    samples are noisy too)."""
    denoise = tree.nodes.new("CompositorNodeDenoise")
    denoise.name = denoise.label = DENOISE_NODE
    denoise.location = (-250, -200)
    tree.links.new(volume.outputs["Image"], denoise.inputs["Image"])
    for socket, name in (("Albedo", "Denoising Albedo"), ("Normal", "Denoising Normal")):
        tree.links.new(volume.outputs[name], denoise.inputs[socket])
    return denoise


def setup_composite(scene, engine='BLENDER_EEVEE', samples=16, denoise=False, meshes=True):
    """Set up the two-scene composite (module docstring), the MIDA layer denoised with denoise;
    meshes False: the MIDA layer alone through the Denoise node. Returns the meshes scene (None
    without). CompositeError (one line, nothing changed) where it cannot."""
    if not meshes and not denoise:
        raise CompositeError("nothing to set up: composite over the meshes, denoise, or both")
    if meshes and not engine_available(scene, engine):
        raise CompositeError(f"the render engine {engine} is not available (enable its add-on)")
    if scene.camera is None:
        raise CompositeError("the scene has no active camera")
    if scene.get(MESH_SCENE_KEY) is None and any(scene == s.get(MESH_SCENE_KEY) for s in bpy.data.scenes):
        raise CompositeError("this is a meshes scene: set up the composite from its MIDA scene")
    if scene.render.engine != 'MIDA':
        scene.render.engine = 'MIDA'
    if denoise:        # the Render Layers node offers the passes' sockets once the engine registers them
        for view_layer in scene.view_layers:
            view_layer.mida.use_pass_denoising_data = True
    if not meshes:
        scene.render.use_compositing = True
        _build_tree(scene, None, denoise=True)
        return None
    mesh_scene = _mesh_scene(scene)
    _copy_output_settings(scene, mesh_scene)
    mesh_scene.camera = scene.camera
    mesh_scene.world = scene.world
    mesh_scene.render.engine = engine
    if engine == 'CYCLES':
        mesh_scene.cycles.samples = samples
    elif hasattr(mesh_scene, "eevee"):
        mesh_scene.eevee.taa_render_samples = samples
    mesh_scene.view_layers[0].use_volumes = False
    _link_objects(scene, mesh_scene)
    for view_layer in scene.view_layers:
        view_layer.mida.meshes_as_holdouts = True
    scene.render.film_transparent = True          # holdouts cut out; Combined premultiplied over nothing
    scene.render.use_compositing = True
    _build_tree(scene, mesh_scene, denoise)
    return mesh_scene


class MIDA_OT_setup_composite(bpy.types.Operator):
    """Render the scene's meshes with EEVEE or Cycles in a second scene that shares them, and composite
    the MIDA volume over them (the meshes are holdouts in MIDA: they hide what lies behind them)"""
    bl_idname = "mida.setup_composite"
    bl_label = "Composite over EEVEE/Cycles"
    bl_options = {'REGISTER', 'UNDO'}

    engine: EnumProperty(name="Mesh Engine", items=ENGINES, default='BLENDER_EEVEE',
                         description="The engine that renders the meshes with their materials and lights")
    samples: IntProperty(name="Samples", default=16, min=1, max=4096,
                         description="Render samples of the meshes scene")
    denoise: BoolProperty(name="Denoise", default=False,
                          description="Denoise the MIDA layer with Blender's Denoise node (OpenImageDenoise), "
                                      "guided by its Denoising Albedo and Normal passes: for path-traced "
                                      "(Cinematic) styles rendered with few samples")
    meshes: BoolProperty(name="Meshes in EEVEE/Cycles", default=True,
                         description="Render the meshes in a second scene with EEVEE or Cycles and composite "
                                     "the volume over them; off: the MIDA layer alone (denoised)")

    @classmethod
    def poll(cls, context):
        return context.scene is not None

    def execute(self, context):
        try:
            mesh_scene = setup_composite(context.scene, self.engine, self.samples, self.denoise, self.meshes)
        except CompositeError as exc:
            self.report({'ERROR'}, f"MIDA: {exc}")
            return {'CANCELLED'}
        tree = context.scene.compositing_node_group.name
        self.report({'INFO'}, f"MIDA: the meshes render in scene '{mesh_scene.name}', composited in '{tree}'"
                    if mesh_scene is not None else f"MIDA: the volume is denoised in '{tree}'")
        return {'FINISHED'}


class MIDA_PT_view_layer_passes(bpy.types.Panel):
    """Properties > View Layer > Passes > MIDA: the engine's passes and the mesh holdouts."""
    bl_label = "MIDA"
    bl_space_type = 'PROPERTIES'
    bl_region_type = 'WINDOW'
    bl_context = "view_layer"
    bl_parent_id = "VIEWLAYER_PT_layer_passes"
    COMPAT_ENGINES = {'MIDA'}

    @classmethod
    def poll(cls, context):
        return context.engine in cls.COMPAT_ENGINES

    def draw(self, context):
        from ..engine import passes
        layout = self.layout
        layout.use_property_split = True
        settings = context.view_layer.mida
        column = layout.column(heading="Include")
        for toggle in passes.TOGGLES:
            column.prop(settings, toggle)
        layout.prop(settings, "meshes_as_holdouts")
        layout.operator(MIDA_OT_setup_composite.bl_idname, icon='NODE_COMPOSITING')
        denoise = layout.operator(MIDA_OT_setup_composite.bl_idname, text="Denoise the Volume", icon='SHADERFX')
        denoise.denoise = True
        denoise.meshes = isinstance(context.scene.get(MESH_SCENE_KEY), bpy.types.Scene)   # keep a composite


classes = (MIDA_OT_setup_composite, MIDA_PT_view_layer_passes)
register, unregister = bpy.utils.register_classes_factory(classes)
