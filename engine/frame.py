"""The one frame renderer, shared by final renders and the Rendered viewport.

A frame is a rect of a full image: the volumes are ray-marched back to front,
each pass compositing over the result of the passes behind it (ping-pong
between two targets), starting from the background. Output: premultiplied
RGBA and the view depth of the first visible sample.
"""

from dataclasses import dataclass

import numpy as np

from .. import gpu_shaders
from ..reference.mida import FAR_DEPTH
from . import volume_cache


@dataclass
class FrameView:
    view: np.ndarray          # world -> view
    proj: np.ndarray          # view -> clip
    full_size: tuple          # (width, height) of the whole image
    rect: tuple               # (x, y, width, height) of the part drawn now


@dataclass
class ResolvedVolume:
    draw: object              # snapshot.VolumeDraw
    entry: object             # volume_cache.CachedVolume
    index_to_world: np.ndarray
    outside: object
    inside: object


def resolve(snapshot, report_error, with_gpu=True):
    """Load (or find cached) voxels for each volume; volumes that fail are reported and skipped."""
    resolved = []
    for draw in snapshot.volumes:
        entry = volume_cache.get(draw.path, draw.grid_name, with_gpu_buffer=with_gpu)
        if entry.error:
            report_error(draw.name, entry.error)
            continue
        outside, inside = draw.outside, draw.inside
        if not draw.ranges_initialized:
            lo, hi = entry.default_range
            outside.low = inside.low = lo
            outside.high = inside.high = hi
        resolved.append(ResolvedVolume(draw, entry, draw.object_matrix @ entry.grid.index_to_object,
                                       outside, inside))
    return resolved


def march_parameters(index_to_world, sample_rate):
    """World step and opacity exponent: the step is the smallest voxel edge / rate."""
    voxel_edge = float(np.linalg.norm(index_to_world[:3, :3], axis=0).min())
    step = voxel_edge / sample_rate
    return step, step / voxel_edge


def _pack_style(style, data_range):
    color = style.compensated_color(*data_range)
    return ([style.low, style.high, style.inverse_width(), style.gamma],
            [color[0], color[1], color[2], style.opacity])


def pack_uniforms(vol, view, use_jitter, frame_number):
    """The MidaFrame uniform block (gpu_shaders/mida_frame.glsl) as float32."""
    grid = vol.entry.grid
    step, exponent = march_parameters(vol.index_to_world, vol.draw.sample_rate)
    world_to_index = np.linalg.inv(vol.index_to_world)
    ndc_to_world = np.linalg.inv(view.proj @ view.view)
    dims = np.array(grid.shape, dtype=np.float64)
    diagonal = float(np.linalg.norm(vol.index_to_world[:3, :3] @ dims))
    max_steps = int(np.ceil(diagonal / step)) + 2
    data_range = (grid.value_min, grid.value_max)
    out_range, out_color = _pack_style(vol.outside, data_range)
    in_range, in_color = _pack_style(vol.inside, data_range)
    x, y, _, _ = view.rect
    values = np.concatenate([
        ndc_to_world.T.ravel(), world_to_index.T.ravel(),   # std140 mat4 is column-major
        view.view[2],
        [*dims, max_steps],
        [step, exponent, 1.0 if use_jitter else 0.0, float(frame_number)],
        [x, y, view.full_size[0], view.full_size[1]],
        [vol.entry.cell_size, *vol.entry.cells.shape[:3]],
        out_range, out_color, in_range, in_color,
    ]).astype(np.float32)
    return values


def _depth_order(resolved, view):
    """Far to near by the view depth of each box centre."""
    def centre_depth(vol):
        centre = vol.index_to_world @ np.append((np.array(vol.entry.grid.shape) - 1) / 2.0, 1.0)
        return float(view.view[2] @ centre)     # view z is negative in front of the camera
    return sorted(resolved, key=centre_depth)


class FrameRenderer:
    """Draws frames; holds no GPU state between frames except the module caches."""

    def draw(self, snapshot, view, report_error):
        """Render view.rect; returns (color, depth) GPU textures of the rect's size."""
        import gpu
        from gpu_extras.batch import batch_for_shader

        resolved = resolve(snapshot, report_error)
        volume_cache.retain({vol.entry.key for vol in resolved}
                            | {volume_cache.cache_key(d.path, d.grid_name) for d in snapshot.volumes})
        _, _, width, height = view.rect
        targets = [(gpu.types.GPUTexture((width, height), format='RGBA32F'),
                    gpu.types.GPUTexture((width, height), format='R32F')) for _ in range(2)]
        bg = (0.0, 0.0, 0.0, 0.0) if snapshot.transparent else (*snapshot.background[:3], 1.0)
        targets[0][0].clear(format='FLOAT', value=bg)
        targets[0][1].clear(format='FLOAT', value=(FAR_DEPTH,))
        if not resolved:
            return targets[0]

        shader = gpu_shaders.get("mida_raymarch")
        batch = batch_for_shader(shader, 'TRIS', {"pos": ((-1.0, -1.0), (3.0, -1.0), (-1.0, 3.0))})
        src = 0
        for vol in _depth_order(resolved, view):
            texture = volume_cache.texture(vol.entry, snapshot.texture_format)
            cells = volume_cache.cells_texture(vol.entry)
            values = pack_uniforms(vol, view, snapshot.use_jitter, snapshot.frame)
            ubo = gpu.types.GPUUniformBuf(gpu.types.Buffer('FLOAT', values.size, values))
            dst = 1 - src
            framebuffer = gpu.types.GPUFrameBuffer(color_slots=targets[dst])
            with framebuffer.bind():
                gpu.state.viewport_set(0, 0, width, height)
                gpu.state.blend_set('NONE')
                gpu.state.depth_test_set('NONE')
                shader.bind()
                shader.uniform_block("frame", ubo)
                shader.uniform_sampler("volume_tex", texture)
                shader.uniform_sampler("cells_tex", cells)
                shader.uniform_sampler("prev_color", targets[src][0])
                shader.uniform_sampler("prev_depth", targets[src][1])
                batch.draw(shader)
            src = dst
        return targets[src]


def read_texture(texture, channels):
    """Copy a float texture to numpy, shape (height, width, channels), row 0 at the bottom."""
    # gpu.types.Buffer exposes multi-dimensional data with Fortran strides
    # over C-ordered memory; the transpose is the memory order.
    memory = np.asarray(texture.read(), dtype=np.float32).T.reshape(-1)
    return memory.reshape(texture.height, texture.width, -1)[..., :channels]
