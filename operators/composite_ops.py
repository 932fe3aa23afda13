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
"""

import bpy
from bpy.props import EnumProperty, IntProperty

MESH_SCENE_KEY = "mida_mesh_scene"     # ID property of the MIDA scene: its meshes scene
TREE_NAME = "MIDA Composite"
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


def _build_tree(scene, mesh_scene):
    tree = scene.compositing_node_group
    if tree is None or tree.name != TREE_NAME and tree.users > 1:
        tree = bpy.data.node_groups.new(TREE_NAME, "CompositorNodeTree")
        scene.compositing_node_group = tree
    tree.nodes.clear()
    if not any(item.in_out == 'OUTPUT' for item in tree.interface.items_tree):
        tree.interface.new_socket("Image", in_out='OUTPUT', socket_type='NodeSocketColor')
    meshes = tree.nodes.new("CompositorNodeRLayers")
    meshes.name = meshes.label = "Meshes"
    meshes.scene = mesh_scene
    meshes.layer = mesh_scene.view_layers[0].name
    meshes.location = (-400, 150)
    volume = tree.nodes.new("CompositorNodeRLayers")
    volume.name = volume.label = "MIDA Volume"
    volume.scene = scene
    volume.layer = bpy.context.view_layer.name if bpy.context.scene == scene else scene.view_layers[0].name
    volume.location = (-400, -200)
    over = tree.nodes.new("CompositorNodeAlphaOver")
    over.name = over.label = "Volume over Meshes"
    over.inputs["Straight Alpha"].default_value = False      # MIDA's colour is premultiplied
    over.location = (0, 0)
    output = tree.nodes.new("NodeGroupOutput")
    output.location = (250, 0)
    tree.links.new(meshes.outputs["Image"], over.inputs["Background"])
    tree.links.new(volume.outputs["Image"], over.inputs["Foreground"])
    tree.links.new(over.outputs["Image"], output.inputs[0])
    return tree


def setup_composite(scene, engine='BLENDER_EEVEE', samples=16):
    """Set up the two-scene composite (module docstring); returns the meshes scene. CompositeError
    (one line, nothing changed) where it cannot."""
    if not engine_available(scene, engine):
        raise CompositeError(f"the render engine {engine} is not available (enable its add-on)")
    if scene.camera is None:
        raise CompositeError("the scene has no active camera")
    if scene.get(MESH_SCENE_KEY) is None and any(scene == s.get(MESH_SCENE_KEY) for s in bpy.data.scenes):
        raise CompositeError("this is a meshes scene: set up the composite from its MIDA scene")
    if scene.render.engine != 'MIDA':
        scene.render.engine = 'MIDA'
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
    _build_tree(scene, mesh_scene)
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

    @classmethod
    def poll(cls, context):
        return context.scene is not None

    def execute(self, context):
        try:
            mesh_scene = setup_composite(context.scene, self.engine, self.samples)
        except CompositeError as exc:
            self.report({'ERROR'}, f"MIDA: {exc}")
            return {'CANCELLED'}
        self.report({'INFO'}, f"MIDA: the meshes render in scene '{mesh_scene.name}', composited in "
                              f"'{context.scene.compositing_node_group.name}'")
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
        for render_pass in passes.PASSES:
            column.prop(settings, render_pass.toggle)
        layout.prop(settings, "meshes_as_holdouts")
        layout.operator(MIDA_OT_setup_composite.bl_idname, icon='NODE_COMPOSITING')


classes = (MIDA_OT_setup_composite, MIDA_PT_view_layer_passes)
register, unregister = bpy.utils.register_classes_factory(classes)
