"""The World's environment texture for the path tracer: read from the World's nodes when an
Environment Texture feeds its Background (the active World Output's Surface), baked once per
content into a small lat-long map (reference/environment.py) and uploaded once as an RGBA32F
texture (world_tex, compiled in as WITH_WORLD_TEXTURE where a pass traces). Any other World (no
nodes, a plain Background, a Background whose colour or strength comes from other nodes) lights by
its plain colour, world.color, as before.
"""

from dataclasses import dataclass
import os

import numpy as np

from ..reference import environment


@dataclass(frozen=True)
class WorldTexture:
    key: tuple                    # the content it was baked from
    radiance: np.ndarray          # (MAP_HEIGHT, MAP_WIDTH, 3) float32, linear, times the Background's strength


def environment_node(world):
    """(Environment Texture node, Background strength) of a World lit by one, else None."""
    tree = getattr(world, "node_tree", None) if world is not None else None
    if tree is None:        # (World.use_nodes is deprecated in Blender 5: a World's nodes always light it)
        return None
    outputs = [n for n in tree.nodes if n.bl_idname == 'ShaderNodeOutputWorld']
    output = next((n for n in outputs if n.is_active_output), outputs[0] if outputs else None)
    if output is None or not output.inputs['Surface'].is_linked:
        return None
    background = output.inputs['Surface'].links[0].from_node
    if background.bl_idname != 'ShaderNodeBackground' or background.inputs['Strength'].is_linked:
        return None
    colour = background.inputs['Color']
    if not colour.is_linked:
        return None
    node = colour.links[0].from_node
    if node.bl_idname != 'ShaderNodeTexEnvironment' or node.image is None or node.inputs['Vector'].is_linked:
        return None
    return node, float(background.inputs['Strength'].default_value)


_baked = {}


def _image_key(image, strength):
    import bpy
    path = bpy.path.abspath(image.filepath, library=image.library) if image.filepath else ""
    mtime = os.path.getmtime(path) if path and os.path.isfile(path) else 0.0
    return (image.name_full, path, mtime, tuple(image.size), image.source, image.colorspace_settings.name,
            strength)


def _pixels(image):
    w, h = image.size
    channels = image.channels
    buf = np.empty(w * h * channels, np.float32)
    image.pixels.foreach_get(buf)
    pixels = buf.reshape(h, w, channels)[..., :3]
    if not image.is_float and image.colorspace_settings.name == 'sRGB':
        pixels = environment.srgb_to_linear(pixels)
    return pixels


def of_world(world):
    """The World's baked environment (WorldTexture), or None where it lights by its plain colour. An
    image edited in memory (generated, packed, painted) is keyed by its pixels too; a file's by its
    modification time."""
    found = environment_node(world)
    if found is None:
        return None
    node, strength = found
    image = node.image
    if image.size[0] < 1 or image.size[1] < 1:
        return None
    key = _image_key(image, strength)
    pixels = None
    if image.is_dirty or image.packed_file is not None or image.source == 'GENERATED' or not key[1]:
        pixels = _pixels(image)
        key += (hash(pixels.tobytes()),)
    cached = _baked.get(key)
    if cached is None:
        if pixels is None:
            pixels = _pixels(image)
        _baked.clear()      # one World at a time
        cached = _baked[key] = WorldTexture(key, environment.bake(pixels, strength))
    return cached


_textures = {}


def texture_of(world_texture):
    """Its RGBA32F GPU texture (uploaded once per content)."""
    import gpu
    tex = _textures.get(world_texture.key)
    if tex is None:
        _textures.clear()
        h, w = world_texture.radiance.shape[:2]
        rgba = np.concatenate([world_texture.radiance, np.ones((h, w, 1), np.float32)], axis=2)
        data = gpu.types.Buffer('FLOAT', rgba.size, rgba.ravel())
        tex = _textures[world_texture.key] = gpu.types.GPUTexture((w, h), format='RGBA32F', data=data)
    return tex


def release():
    _textures.clear()
