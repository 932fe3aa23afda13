"""MIDA's render passes beyond Combined and Depth, and the view-layer toggles that enable them.

Every pass is a variant of the frame drawn by the one frame renderer (FrameRenderer.draw) on a
changed snapshot, so a pass is exactly what the frame would be with those styles:

- Inside Only (RGBA): the frame with every outside region's mode set to Hidden.
- Outside Only (RGBA): the frame with every inside region's mode set to Hidden.
- Inside Mask (value): the alpha of Inside Only, i.e. the accumulated opacity of the inside
  region's samples along the ray (the coverage of the inside region, 0..1).
- Envelope (value): the alpha of a frame with both regions hidden and the envelope surface drawn
  at opacity 1: 1 where the pixel's ray crosses the painted envelope's surface (in front of any
  opaque mesh), 0 elsewhere, whatever the surface opacity the user chose for the look.

Two passes, Cycles' names, are no variant but more outputs of the frame's own draw (a march variant
compiled with WITH_DENOISE_DATA, drawn only while they are on), averaged over the samples as the
colour is, for the compositor's Denoise node (OpenImageDenoise):

- Denoising Albedo (RGB): the frame with each path-traced camera path's radiance replaced by the
  albedo of its first collision (Mode.monte_carlo, its GLSL's <mode>_albedo): the mean over samples
  is the albedo the pixel's paths first met, times their coverage, over what lies behind. Samples
  of the other modes count with their own colour (they hold no noise the denoiser should take
  away, and the colour as its own albedo tells OIDN to keep it), so are the world colour and the
  meshes behind.
- Denoising Normal (XYZ): the world-space normal where the ray first meets the volume (the first
  visible sample, or a path's first collision: the gradient's, facing the camera), weighted by its
  coverage, over the passes behind; zero where nothing is met.

All variants are drawn on a transparent film (premultiplied RGBA over nothing, so they composite
with Alpha Over), without the envelope surface and the 2D envelope's tint (except Envelope's
surface), and with the scene's meshes as holdouts: they stop the rays, as in Combined, but are not
drawn, so the passes hold the volume alone. A pass that is not enabled is not drawn.
"""

from dataclasses import dataclass, replace

import bpy


@dataclass(frozen=True)
class Pass:
    name: str          # the render pass name (compositor socket, EXR layer)
    toggle: str        # its ViewLayer.mida property
    channels: int      # 4 (RGBA) or 1 (the variant's alpha)
    chan_id: str
    kind: str          # register_pass type
    description: str


PASSES = (
    Pass("Envelope", "use_pass_envelope", 1, "X", 'VALUE',
         "1 where the ray crosses the envelope's surface, drawn alone at opacity 1 (both regions hidden)"),
    Pass("Inside Mask", "use_pass_inside_mask", 1, "X", 'VALUE',
         "Coverage of the inside region along the ray: the alpha of Inside Only"),
    Pass("Inside Only", "use_pass_inside_only", 4, "RGBA", 'COLOR',
         "The volume with its outside region hidden (premultiplied, transparent film, meshes as holdouts)"),
    Pass("Outside Only", "use_pass_outside_only", 4, "RGBA", 'COLOR',
         "The volume with its inside region hidden (premultiplied, transparent film, meshes as holdouts)"),
    Pass("Denoising Albedo", "use_pass_denoising_data", 3, "RGB", 'COLOR',
         "The albedo of each path's first collision (the colour of the other modes' samples), for the Denoise node"),
    Pass("Denoising Normal", "use_pass_denoising_data", 3, "XYZ", 'VECTOR',
         "The world-space normal where the ray first meets the volume, for the Denoise node"),
)
TOGGLES = tuple(dict.fromkeys(p.toggle for p in PASSES))     # the panel's rows (the denoising data share one)

# The variant snapshot each pass reads from (Inside Mask shares Inside Only's draw)
VARIANT_OF = {"Envelope": "envelope", "Inside Mask": "inside", "Inside Only": "inside", "Outside Only": "outside"}
# The frame's own outputs each denoising pass reads (FrameRenderer.draw with denoise_data)
DENOISING_DATA = {"Denoising Albedo": "albedo", "Denoising Normal": "normal"}


def enabled(view_layer):
    """The passes the view layer enables (none when it has no MIDA settings)."""
    settings = getattr(view_layer, "mida", None)
    if settings is None:
        return ()
    return tuple(p for p in PASSES if getattr(settings, p.toggle))


def variants_of(wanted):
    """The variant snapshots ('inside', 'outside', 'envelope') the wanted passes read."""
    return {VARIANT_OF[p.name] for p in wanted if p.name in VARIANT_OF}


def wants_denoising_data(wanted):
    """Whether the frame's draw must write the denoising data (albedo, normal)."""
    return any(p.name in DENOISING_DATA for p in wanted)


def pass_values(wanted, variant_colors, denoising):
    """{pass name: (h, w, channels) float32} of the wanted passes, from the variants' mean colours
    ({variant: (h, w, 4)}) and the frame's denoising data ({'albedo' | 'normal': (h, w, 4)})."""
    values = {}
    for render_pass in wanted:
        if render_pass.name in DENOISING_DATA:
            values[render_pass.name] = denoising[DENOISING_DATA[render_pass.name]][..., :render_pass.channels]
        else:
            color = variant_colors[VARIANT_OF[render_pass.name]]
            values[render_pass.name] = color if render_pass.channels == 4 else color[..., 3:4]
    return values


def variant(snapshot, which):
    """The snapshot a pass variant draws: 'inside', 'outside' (the other region hidden) or
    'envelope' (both hidden, the surface at opacity 1). The snapshot itself is not changed."""
    volumes = []
    for vol in snapshot.volumes:
        outside = replace(vol.outside, mode="hidden") if which in ("inside", "envelope") else vol.outside
        inside = replace(vol.inside, mode="hidden") if which in ("outside", "envelope") else vol.inside
        envelope = vol.envelope
        if envelope is not None:
            # shares the frame's rows cache: the element rows do not depend on the opacity
            envelope = replace(envelope, opacity=1.0 if which == "envelope" else 0.0)
        volumes.append(replace(vol, outside=outside, inside=inside, envelope=envelope))
    screen = replace(snapshot.screen, opacity=0.0) if snapshot.screen is not None else None
    mesh_draws = [replace(m, holdout=True) for m in snapshot.meshes]
    return replace(snapshot, volumes=volumes, transparent=True, screen=screen, meshes=mesh_draws)


def _update_passes(settings, context):
    """Blender asks the engine for the layer's passes again (update_render_passes), as Cycles does."""
    scene = settings.id_data
    for view_layer in getattr(scene, "view_layers", ()):
        if view_layer.mida == settings:
            view_layer.update_render_passes()


class MIDA_ViewLayerSettings(bpy.types.PropertyGroup):
    """MIDA settings of a view layer: its extra passes and whether its meshes are holdouts."""
    use_pass_envelope: bpy.props.BoolProperty(name="Envelope", description=PASSES[0].description,
                                              update=_update_passes)
    use_pass_inside_mask: bpy.props.BoolProperty(name="Inside Mask", description=PASSES[1].description,
                                                 update=_update_passes)
    use_pass_inside_only: bpy.props.BoolProperty(name="Inside Only", description=PASSES[2].description,
                                                 update=_update_passes)
    use_pass_outside_only: bpy.props.BoolProperty(name="Outside Only", description=PASSES[3].description,
                                                  update=_update_passes)
    use_pass_denoising_data: bpy.props.BoolProperty(
        name="Denoising Data", update=_update_passes,
        description="Denoising Albedo and Denoising Normal, as Cycles names them, for the compositor's Denoise "
                    "node (OpenImageDenoise): a path-traced (Cinematic) render of few samples, cleaned")
    meshes_as_holdouts: bpy.props.BoolProperty(
        name="Meshes as Holdouts",
        description="In this view layer the MIDA engine renders every mesh as a holdout: it stops the rays "
                    "but is not drawn (alpha 0), for compositing the volume over an EEVEE or Cycles render "
                    "of the meshes. Objects and collections marked Holdout are holdouts in any case")


def register():
    bpy.utils.register_class(MIDA_ViewLayerSettings)
    bpy.types.ViewLayer.mida = bpy.props.PointerProperty(type=MIDA_ViewLayerSettings)


def unregister():
    del bpy.types.ViewLayer.mida
    bpy.utils.unregister_class(MIDA_ViewLayerSettings)
