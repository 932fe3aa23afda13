"""All user data is Blender data: property groups on Volume and Scene datablocks.

Property paths (for scripts and keyframes):
  volume.mida.grid_name, volume.mida.sample_rate
  volume.mida.outside.<style>, volume.mida.inside.<style>
      style = mode, range_low, range_high, base_color, gamma, opacity,
              brightness, brightness_floor, iso_value, absorption, use_ramp, density, anisotropy, max_bounces,
              surface, surface_specular, surface_shininess,
              ramp (a Texture whose color_ramp is the transfer function: ramp.color_ramp.elements[i].color,
              .position, keyframed on the texture)
  volume.mida.envelope_resolution, envelope_color, envelope_opacity, envelope_consistent_normals
  volume.mida.region_source ('ENVELOPE' or 'LABELS': what the inside style draws)
  volume.mida.labels[i].name / color / filepath / show, volume.mida.active_label
  volume.mida.slices[i].object / show / source / level / window / interpolation / opacity / cut,
      volume.mida.active_slice (slice planes, MPR: operators/slice_ops.py)
  the envelope: engine.envelope_data.envelope_of(volume_object), a child MetaBall object whose
      data has mida_envelope = True (volume.mida.envelope reads and sets it for scripts)
  scene.mida.texture_format, scene.mida.use_jitter
  scene.mida.screen_strokes[i].location / radius / use_negative, scene.mida.screen_threshold,
  scene.mida.show_envelope_edges, scene.mida.screen_color, scene.mida.screen_opacity
  scene.mida.brush.<setting>: the Envelope Brush's (paint/props.py)
  volume_object.mida_cut.cutters[i].object / enabled / shape / invert / action / combine / cap / cap_level /
      cap_window / use_cut_normal, volume_object.mida_cut.active: the cutters (on the object: see MIDA_Cutter)
"""

import bpy
from bpy.props import (BoolProperty, CollectionProperty, EnumProperty, FloatProperty, FloatVectorProperty,
                       IntProperty, PointerProperty, StringProperty)

from .engine import envelope_data
from .envelope import field
from . import modes
from .constants import LUT_SIZE
from .preferences import DEFAULT_GPU_MEMORY_MB, DEFAULT_NAVIGATION_FPS, DEFAULT_TEXTURE_MB
from .reference.style import DEFAULT_COMPENSATION, DEFAULT_FLOOR, STYLE_DEFAULTS, RegionStyle


def _tag_owner(self, context):
    # Script edits of add-on properties do not reach the evaluated copies that
    # the engine reads unless the datablock is tagged.
    self.id_data.update_tag()


def _range_chosen(self, context):
    """Any edit of a range (panel, script, preset, copy) chooses it: without this the histogram
    default silently wins in F12 and background renders."""
    volume = self.id_data
    if isinstance(volume, bpy.types.Volume) and not volume.is_evaluated and not volume.mida.ranges_initialized:
        volume.mida.ranges_initialized = True
    volume.update_tag()


def _visible_range(style):
    """The range the renderer draws a style with: its own once chosen, else the histogram's
    (engine/frame.py resolve)."""
    volume = style.id_data
    if isinstance(volume, bpy.types.Volume) and volume.filepath:
        from .engine import snapshot, volume_cache
        if not snapshot.ranges_chosen(volume):
            entry = volume_cache.get(snapshot.volume_file(volume), volume.mida.grid_name)
            if not entry.error:
                return tuple(entry.default_range)
    return style.range_low, style.range_high


def _mode_chosen(self, context):
    """A style chosen for a mode gets what the mode needs where it lacks it (modes.Mode.initial_state:
    DVR 2D's first rectangle over the visible range)."""
    volume = self.id_data
    initial_state = modes.MODES[self.mode].initial_state
    if initial_state is not None and not volume.is_evaluated:
        values = initial_state(self, _visible_range(self))
        if values:
            self.set_values(values)
    volume.update_tag()


class MIDA_TFRectangle(bpy.types.PropertyGroup):
    """One primitive of a 2D transfer function: a rectangle in value x gradient magnitude."""
    name: StringProperty(name="Name", default="Rectangle")
    value_low: FloatProperty(name="Value Low", description="Lowest value, data units", default=0.0,
                             soft_min=-4096.0, soft_max=65535.0, update=_tag_owner)
    value_high: FloatProperty(name="Value High", default=1.0, soft_min=-4096.0, soft_max=65535.0, update=_tag_owner)
    gradient_low: FloatProperty(
        name="Gradient Low", description="Lowest gradient magnitude, in fractions of the style's range per voxel",
        default=0.0, min=0.0, soft_max=1.0, update=_tag_owner)
    gradient_high: FloatProperty(name="Gradient High", default=1.0, min=0.0, soft_max=1.0, update=_tag_owner)
    color: FloatVectorProperty(name="Color", subtype='COLOR', size=4, min=0.0, max=1.0,
                               default=(1.0, 0.9, 0.8, 0.5), update=_tag_owner)

    def as_tuple(self):
        return (self.value_low, self.value_high, self.gradient_low, self.gradient_high, *self.color)


class MIDA_RegionStyle(bpy.types.PropertyGroup):
    """How the samples of one region (inside or outside the envelope) are drawn: by its mode (modes/),
    which reads some of these properties (Mode.properties)."""

    mode: EnumProperty(
        name="Mode", description="How this region's samples are drawn",
        items=[(m.name, m.label, m.description) for m in modes.MODES.values()], default="mida",
        update=_mode_chosen)

    range_low: FloatProperty(
        name="Low", description="Lowest visible value, in data units (HU for CT)",
        default=0.0, soft_min=-4096.0, soft_max=65535.0, step=100, precision=1, update=_range_chosen)
    range_high: FloatProperty(
        name="High", description="Highest visible value, in data units; values outside "
        "the range are invisible, an empty range hides the region",
        default=1.0, soft_min=-4096.0, soft_max=65535.0, step=100, precision=1, update=_range_chosen)
    base_color: FloatVectorProperty(
        name="Base Color", subtype='COLOR', size=3, min=0.0, soft_max=1.0,
        default=(1.0, 0.93, 0.85), update=_tag_owner)
    gamma: FloatProperty(
        name="Gamma", description="-1: direct volume rendering, 0: MIDA, +1: maximum intensity projection",
        default=0.0, min=-1.0, max=1.0, update=_tag_owner)
    opacity: FloatProperty(
        name="Opacity", description="Opacity of a sample at the top of the range, per voxel of travel",
        default=1.0, min=0.0, max=1.0, subtype='FACTOR', update=_tag_owner)
    brightness: FloatProperty(
        name="Brightness Compensation",
        description="Brightens wide ranges, which MIDA draws dimmer (factor k in base * (k * range / data range + floor))",
        default=DEFAULT_COMPENSATION, min=0.0, soft_max=4.0, update=_tag_owner)
    brightness_floor: FloatProperty(
        name="Brightness Floor", description="Colour gain for very narrow ranges",
        default=DEFAULT_FLOOR, min=0.0, soft_max=4.0, update=_tag_owner)

    iso_value: FloatProperty(
        name="Iso Value", description="Isosurface: the value of the surface, in data units",
        default=STYLE_DEFAULTS.iso_value, soft_min=-4096.0, soft_max=65535.0, step=100, precision=1,
        update=_tag_owner)
    absorption: FloatProperty(
        name="Absorption", description="DVR: absorption per unit of length (Blender units) where the ramp's "
        "opacity is 1; a slab of thickness L lets exp(-absorption opacity L) through, whatever the voxel size "
        "and sampling rate (1000 is 1/mm for scans imported at 0.001 units/mm)",
        default=STYLE_DEFAULTS.absorption, min=0.0, soft_max=20000.0, update=_tag_owner)
    density: FloatProperty(
        name="Density", description="Cinematic: extinction per unit of length (Blender units) where the ramp's "
        "opacity is 1 (the mean free path is 1 / (density opacity))",
        default=STYLE_DEFAULTS.density, min=0.0, soft_max=20000.0, update=_tag_owner)
    anisotropy: FloatProperty(
        name="Anisotropy", description="Cinematic: the Henyey-Greenstein phase function's g: -1 scatters light "
        "back, 0 evenly, +1 forward", default=STYLE_DEFAULTS.anisotropy, min=-0.95, max=0.95, update=_tag_owner)
    max_bounces: IntProperty(
        name="Max Bounces", description="Cinematic: scattering events of a light path at most (1: single "
        "scattering)", default=STYLE_DEFAULTS.max_bounces, min=1, max=1024, soft_max=64, update=_tag_owner)
    surface: FloatProperty(
        name="Surface", description="Cinematic: hybrid scattering (Kroes et al. 2012): where the gradient is strong a "
        "collision scatters by a surface BRDF (Lambert in the ramp's colour plus a Blinn-Phong lobe: Surface Specular, "
        "Surface Shininess) "
        "with probability 1 - exp(-25 surface^3 gradient); 0: the phase function everywhere",
        default=STYLE_DEFAULTS.surface, min=0.0, max=1.0, subtype='FACTOR', update=_tag_owner)
    surface_specular: FloatProperty(
        name="Surface Specular", description="Cinematic: the surface BRDF's normalised Blinn-Phong lobe's share of "
        "the scattered light (the Lambert part, coloured by the ramp, has the rest)",
        default=STYLE_DEFAULTS.surface_specular, min=0.0, max=1.0, subtype='FACTOR', update=_tag_owner)
    surface_shininess: FloatProperty(
        name="Surface Shininess", description="Cinematic: the surface BRDF's specular exponent",
        default=STYLE_DEFAULTS.surface_shininess, min=1.0, soft_max=256.0, update=_tag_owner)

    shade: BoolProperty(
        name="Shading", description="Blinn-Phong shading of the sample colour by the gradient's normal",
        default=False, update=_tag_owner)
    light_source: EnumProperty(
        name="Light", description="What lights the shading",
        items=[('HEADLIGHT', "Headlight", "A white light at the camera"),
               ('SCENE', "Scene Lights", "The scene's sun, point and spot lights (keyframed lights animate); "
                "the headlight when the scene has none")], default='HEADLIGHT', update=_tag_owner)
    ambient: FloatProperty(name="Ambient", default=STYLE_DEFAULTS.ambient, min=0.0, soft_max=1.0,
                           update=_tag_owner)
    diffuse: FloatProperty(name="Diffuse", default=STYLE_DEFAULTS.diffuse, min=0.0, soft_max=2.0,
                           update=_tag_owner)
    specular: FloatProperty(name="Specular", default=STYLE_DEFAULTS.specular, min=0.0, soft_max=2.0,
                            update=_tag_owner)
    shininess: FloatProperty(name="Shininess", description="Specular exponent", default=STYLE_DEFAULTS.shininess,
                             min=1.0, soft_max=256.0, update=_tag_owner)
    gradient_opacity: FloatProperty(
        name="Gradient Opacity", description="Opacity modulated by the gradient's magnitude: 0 off, 1 flat regions "
        "are transparent and boundaries keep their opacity", default=0.0, min=0.0, max=1.0, subtype='FACTOR',
        update=_tag_owner)
    shadow_strength: FloatProperty(
        name="Shadows", description="Shadows from the scene's lights: what is drawn between a sample and a light "
        "(each sample's own region's style) attenuates it; 0 off", default=STYLE_DEFAULTS.shadow_strength,
        min=0.0, max=1.0, subtype='FACTOR', update=_tag_owner)
    ao_strength: FloatProperty(
        name="Ambient Occlusion", description="Darkens the ambient light (and the headlight) where what is drawn "
        "around a sample, within the radius, occludes it; 0 off", default=STYLE_DEFAULTS.ao_strength,
        min=0.0, max=1.0, subtype='FACTOR', update=_tag_owner)
    ao_radius: FloatProperty(
        name="AO Radius", description="How far around a sample the ambient occlusion looks (scene units)",
        default=STYLE_DEFAULTS.ao_radius, min=0.0, soft_max=1.0, subtype='DISTANCE', update=_tag_owner)
    tf2d: CollectionProperty(type=MIDA_TFRectangle, name="2D Transfer Function",
                             description="DVR (2D TF): rectangles in value x gradient magnitude")
    tf2d_index: IntProperty(name="Active Rectangle", default=0, min=0)
    use_ramp: BoolProperty(
        name="Color Ramp", description="MIDA: colour by value from the style's colour ramp in place of the "
        "base colour (the accumulation is unchanged)", default=False, update=_tag_owner)
    # A PropertyGroup cannot hold a ColorRamp; a Texture datablock can (Blender's own home for a
    # standalone ramp): saved with the .blend through this pointer, its elements keyframable on the
    # texture, evaluated by the depsgraph with the volume that points at it.
    ramp: PointerProperty(
        type=bpy.types.Texture, name="Ramp Texture", description="The texture whose colour ramp is this "
        "style's transfer function (colour and opacity over the range); DVR without one ramps the base "
        "colour from transparent to opaque", update=_tag_owner)

    def ramp_points(self):
        """The ColorRamp sampled at the lookup texture's texel centres, as RegionStyle.ramp points
        (position, r, g, b, opacity); () without a ramp texture."""
        texture = self.ramp
        if texture is None or texture.color_ramp is None:
            return ()
        ramp = texture.color_ramp
        last = LUT_SIZE - 1
        return tuple((i / last, *ramp.evaluate(i / last)) for i in range(LUT_SIZE))

    def set_ramp(self, points):
        """Set the style's colour ramp to points ((position, r, g, b, opacity), ...), linear, making
        the style's ramp texture if it has none (presets call this; a ramp texture another style
        shares is copied first, so that only this style changes)."""
        texture = self.ramp
        if texture is None or texture.users > 1:
            texture = texture.copy() if texture is not None else bpy.data.textures.new(
                f"MIDA Ramp {self.id_data.name}", type='BLEND')
            texture.use_color_ramp = True
            self.ramp = texture
        ramp = texture.color_ramp
        ramp.interpolation = 'LINEAR'
        elements = ramp.elements
        while len(elements) > len(points):
            elements.remove(elements[-1])
        while len(elements) < len(points):
            elements.new(0.5)
        for element, (position, r, g, b, a) in zip(elements, sorted(points)):
            element.position, element.color = position, (r, g, b, a)
        self.id_data.update_tag()
        return texture

    def to_style(self):
        mode = modes.MODES[self.mode]
        uses_ramp = "ramp" in mode.properties and (self.use_ramp or not mode.ramp_optional)
        return RegionStyle(self.range_low, self.range_high, tuple(self.base_color), self.gamma,
                           self.opacity, self.brightness, self.brightness_floor, mode=self.mode,
                           iso_value=self.iso_value, absorption=self.absorption,
                           use_ramp=self.use_ramp and self.ramp is not None, shade=self.shade,
                           light_source=self.light_source, ambient=self.ambient, diffuse=self.diffuse,
                           specular=self.specular, shininess=self.shininess,
                           gradient_opacity=self.gradient_opacity, shadow_strength=self.shadow_strength,
                           ao_strength=self.ao_strength, ao_radius=self.ao_radius,
                           density=self.density, anisotropy=self.anisotropy, max_bounces=self.max_bounces,
                           surface=self.surface, surface_specular=self.surface_specular,
                           surface_shininess=self.surface_shininess,
                           ramp=self.ramp_points() if uses_ramp else (),
                           tf2d=tuple(r.as_tuple() for r in self.tf2d) if "tf2d" in mode.properties else ())

    FIELDS = ("mode", "range_low", "range_high", "base_color", "gamma", "opacity", "brightness",
              "brightness_floor", "iso_value", "absorption", "use_ramp", "ramp", "shade", "light_source", "ambient",
              "diffuse", "specular", "shininess", "gradient_opacity", "shadow_strength", "ao_strength", "ao_radius",
              "density", "anisotropy", "max_bounces", "surface",
              "surface_specular", "surface_shininess")

    def values(self):
        values = {name: getattr(self, name) if name != "base_color" else tuple(self.base_color)
                  for name in self.FIELDS}
        values["tf2d"] = [r.as_tuple() for r in self.tf2d]
        return values

    def set_values(self, values):
        """Set the style's properties; a ramp texture from another style is copied, so that editing
        one style's ramp never changes another's."""
        for name, value in values.items():
            if name == "tf2d":
                self.tf2d.clear()
                for v0, v1, g0, g1, *color in value:
                    rect = self.tf2d.add()
                    rect.value_low, rect.value_high, rect.gradient_low, rect.gradient_high = v0, v1, g0, g1
                    rect.color = color
                continue
            if name == "ramp" and value is not None and value != self.ramp:
                value = value.copy()
            setattr(self, name, value)


class MIDA_Label(bpy.types.PropertyGroup):
    """A segmentation mask of the volume, stored in its own .vdb (grid 'mask', the scan's voxels;
    operators/label_ops.py grows, extracts and removes them)."""
    name: StringProperty(name="Name", default="Label")
    color: FloatVectorProperty(name="Colour", subtype='COLOR', size=3, min=0.0, max=1.0, default=(0.90, 0.85, 0.70),
                               update=_tag_owner,
                               description="Colour of the label: in the Label Colours mode, and its mesh's material")
    filepath: StringProperty(name="File", subtype='FILE_PATH', options={'PATH_SUPPORTS_BLEND_RELATIVE'},
                             description="The label's mask .vdb, relative ('//') where the .blend is saved",
                             update=_tag_owner)
    voxel_count: IntProperty(name="Voxels", min=0, description="Voxels in the label")
    range_low: FloatProperty(name="Low", description="Low end of the value range it was grown in")
    range_high: FloatProperty(name="High", description="High end of the value range it was grown in")
    show: BoolProperty(name="Show", default=True, update=_tag_owner,
                       description="Part of the inside region where the volume's Region is Labels, and drawn "
                                   "by the Label Colours mode")
    map_value: IntProperty(name="Map Value", default=0, min=0, max=255, update=_tag_owner,
                           description="0: File is this label's mask; 1-255: this label's number in the label "
                                       "map File (an imported segmentation, docs/segmentation.md)")
    opacity: FloatProperty(name="Opacity", default=1.0, min=0.0, max=1.0, subtype='FACTOR', update=_tag_owner,
                           description="Opacity of the label's surface in the Label Colours mode (an imported "
                                       "colour table's, else 1)")


def _slice_object_poll(self, obj):
    return obj.type in {'MESH', 'EMPTY'}


class MIDA_Slice(bpy.types.PropertyGroup):
    """A slice plane (MPR): an object whose rectangle shows the scan's values, blended into the volume at
    its depth (a plane mesh: its vertices' box in x and y; an Empty: its display size in x and y). It
    moves and keyframes as the object does; its window, opacity and cut keyframe here."""
    name: StringProperty(name="Name", default="Slice")
    object: PointerProperty(type=bpy.types.Object, name="Object", poll=_slice_object_poll, update=_tag_owner,
                            description="The plane mesh or Empty that places the slice")
    show: BoolProperty(name="Show", default=True, update=_tag_owner, description="Draw the slice")
    source: EnumProperty(
        name="Colours", default='GREY', update=_tag_owner, description="How the slice colours the scan's values",
        items=[('GREY', "Window", "Greyscale through the window (level and width)"),
               ('OUTSIDE', "Outside Ramp", "The outside style's colour ramp over its range (greyscale through "
                "the window where its mode has no ramp)"),
               ('INSIDE', "Inside Ramp", "The inside style's colour ramp over its range (greyscale through the "
                "window where its mode has no ramp)")])
    level: FloatProperty(name="Level", default=0.5, update=_tag_owner,
                         description="Centre of the greyscale window, data units")
    window: FloatProperty(name="Window", default=1.0, min=1e-6, update=_tag_owner,
                          description="Width of the greyscale window, data units")
    interpolation: EnumProperty(
        name="Interpolation", default='LINEAR', update=_tag_owner,
        items=[('LINEAR', "Linear", "Trilinear between the voxels (the renderer's samples)"),
               ('NEAREST', "Nearest", "The nearest voxel's value: the voxels show as blocks")])
    opacity: FloatProperty(name="Opacity", default=1.0, min=0.0, max=1.0, subtype='FACTOR', update=_tag_owner,
                           description="1: opaque, hides what lies behind it")
    cut: BoolProperty(name="Cut", default=False, update=_tag_owner,
                      description="Cut the volume away on the camera's side of the slice's plane")


class MIDA_VolumeSettings(bpy.types.PropertyGroup):
    grid_name: StringProperty(
        name="Grid", description="Grid to render; empty picks the first scalar grid", update=_tag_owner)
    sample_rate: FloatProperty(
        name="Samples per Voxel", description="Ray samples per voxel edge; the look stays the same, "
        "higher is smoother and slower", default=1.0, min=0.1, soft_max=4.0, max=16.0, update=_tag_owner)
    ranges_initialized: BoolProperty(
        name="Ranges Initialized", description="The visible ranges were set from the histogram or by the user "
        "(any edit of a range sets it); until then renders use the histogram range",
        default=False, options={'HIDDEN'}, update=_tag_owner)
    envelope_resolution: IntProperty(
        name="Field Resolution", description="Texels of the baked envelope field along the volume's longest axis",
        default=128, min=8, max=512, update=_tag_owner)
    envelope_color: FloatVectorProperty(
        name="Envelope Color", subtype='COLOR', size=3, min=0.0, max=1.0, default=(0.35, 0.7, 1.0),
        update=_tag_owner)
    envelope_opacity: FloatProperty(
        name="Envelope Opacity", description="Opacity of the envelope surface: 0 invisible, 1 opaque",
        default=0.0, min=0.0, max=1.0, subtype='FACTOR', update=_tag_owner)
    envelope_consistent_normals: BoolProperty(
        name="Cut Surface Normals", default=True, update=_tag_owner,
        description="Shade the tissue next to the envelope's surfaces (3D and 2D), where the two styles meet, "
        "with the surface's own normal instead of the data's gradient: a cut wall reads as a surface, not as noise "
        "(consistent clipping)")
    source: StringProperty(
        name="Source", description="The scan this volume was imported from", options={'HIDDEN'})
    modality: StringProperty(
        name="Modality", description="DICOM modality of the scan (CT, MR, ...), empty when unknown",
        options={'HIDDEN'})
    units: StringProperty(name="Units", description="Unit of the voxel values (HU for CT)", options={'HIDDEN'})
    outside: PointerProperty(type=MIDA_RegionStyle, name="Outside",
                             description="Style of everything outside the envelope")
    inside: PointerProperty(type=MIDA_RegionStyle, name="Inside",
                            description="Style of everything inside the envelope")
    region_source: EnumProperty(
        name="Inside Region", default='ENVELOPE', update=_tag_owner,
        description="What the inside style draws: the envelope's inside, or the labels marked as shown",
        items=[('ENVELOPE', "Envelope", "Inside the painted envelope (and the 2D screen envelope)"),
               ('LABELS', "Labels", "Where a shown label's mask is set (and inside the 2D screen envelope); "
                "the 3D envelope is not used")])
    labels: CollectionProperty(type=MIDA_Label, name="Labels", description="Segmentation masks of this volume")
    active_label: IntProperty(name="Active Label", default=0, min=-1)
    slices: CollectionProperty(type=MIDA_Slice, name="Slices", description="Slice planes showing the scan (MPR)")
    active_slice: IntProperty(name="Active Slice", default=0, min=-1)

    # Not a PointerProperty: see engine/envelope_data.py for why nothing points at the envelope.
    @property
    def envelope(self):
        """The envelope of the first object that shows this volume, or None (for scripts;
        envelope_data.envelope_of takes the object itself)."""
        for obj in envelope_data.users_of(self.id_data.original):
            env = envelope_data.envelope_of(obj)
            if env is not None:
                return env
        return None

    @envelope.setter
    def envelope(self, env):
        """None stops using the current envelope; a MetaBall object becomes the envelope of the
        first object that shows this volume (marked and parented, keeping its world transform)."""
        owners = envelope_data.users_of(self.id_data.original)
        if not owners:
            raise ValueError("no object shows this volume")
        current = envelope_data.envelope_of(owners[0])
        if env is not None:
            if env.type != 'META' or env.data is None:
                raise ValueError(f"{env.name} is not a MetaBall object")
            envelope_data.attach(env, owners[0])        # raises for linked data: nothing changed
        if current is not None and current != env:
            envelope_data.detach(current)


class MIDA_ScreenStroke(bpy.types.PropertyGroup):
    """One circle of the 2D screen-space envelope, in normalised camera-frame coordinates."""
    location: FloatVectorProperty(
        name="Location", size=2, description="Centre in the camera frame: (0, 0) bottom left, (1, 1) top right",
        default=(0.5, 0.5), update=_tag_owner)
    radius: FloatProperty(
        name="Radius", description="Radius in frame heights", default=0.1, min=0.0, soft_max=1.0, update=_tag_owner)
    strength: FloatProperty(name="Strength", default=field.DEFAULT_STIFFNESS, min=0.0, max=10.0, update=_tag_owner)
    use_negative: BoolProperty(name="Negative", description="Erase instead of add", default=False,
                               update=_tag_owner)


class MIDA_SceneSettings(bpy.types.PropertyGroup):
    texture_format: EnumProperty(
        name="Volume Precision",
        items=[('R16F', "Half Float", "16-bit float textures: half the memory, about 3 significant digits"),
               ('R32F', "Float", "32-bit float textures: exact values, twice the memory")],
        default='R32F', update=_tag_owner)
    use_jitter: BoolProperty(
        name="Jitter", description="Offset each ray's start per pixel and frame to avoid wood-grain rings",
        default=True, update=_tag_owner)
    render_samples: IntProperty(
        name="Render Samples", description="Jittered frames averaged per pixel in a final render: more "
        "samples remove the jitter grain (the noise falls as 1 / sqrt(samples)), each costs a frame",
        default=8, min=1, soft_max=64, max=4096, update=_tag_owner)
    viewport_samples: IntProperty(
        name="Viewport Samples", description="Jittered frames the Rendered viewport averages while nothing "
        "changes, one per redraw (0: keep refining)", default=16, min=0, soft_max=64, max=4096,
        update=_tag_owner)
    screen_strokes: CollectionProperty(type=MIDA_ScreenStroke, name="Screen Envelope")
    screen_threshold: FloatProperty(
        name="Screen Threshold", description="The 2D envelope holds the pixels whose summed falloff exceeds this",
        default=field.DEFAULT_THRESHOLD, min=0.01, max=10.0, update=_tag_owner)
    show_envelope_edges: BoolProperty(
        name="Show Envelope Edges", description="Draw the 2D envelope as an outline instead of a fill",
        default=False, update=_tag_owner)
    screen_color: FloatVectorProperty(
        name="Screen Envelope Color", subtype='COLOR', size=3, min=0.0, max=1.0, default=(0.35, 0.7, 1.0),
        update=_tag_owner)
    screen_opacity: FloatProperty(
        name="Screen Envelope Opacity", default=0.25, min=0.0, max=1.0, subtype='FACTOR', update=_tag_owner)


class MIDA_Preferences(bpy.types.AddonPreferences):
    bl_idname = __package__

    gpu_memory_mb: IntProperty(
        name="Volume Memory Budget", description="Volumes whose texture would need more GPU memory than this "
        "(or exceed the GPU's 3D texture size) render through a downsampled copy; the file keeps full resolution",
        default=DEFAULT_GPU_MEMORY_MB, min=1, soft_max=65536, subtype='NONE')

    texture_mb: IntProperty(
        name="Largest Volume Texture", description="A volume whose one 3D texture would be larger than this "
        "(or exceed the GPU's 3D texture size) is uploaded as bricks, up to 8, and still renders at full "
        "resolution; raise it on GPUs that take larger textures", default=DEFAULT_TEXTURE_MB, min=1,
        soft_max=16384, subtype='NONE')

    navigation_fps: IntProperty(
        name="Navigation Frame Rate", description="While the view or a setting changes, the Rendered "
        "viewport draws at a reduced resolution (1/2 to 1/4 per axis) chosen from the measured frame times "
        "to hold this rate; full resolution as soon as nothing changes", default=DEFAULT_NAVIGATION_FPS,
        min=1, soft_max=120, max=1000)

    def draw(self, context):
        self.layout.prop(self, "gpu_memory_mb", text="Volume Memory Budget (MB)")
        self.layout.prop(self, "texture_mb", text="Largest Volume Texture (MB)")
        self.layout.prop(self, "navigation_fps", text="Navigation Frame Rate (FPS)")


def _cutter_object_poll(self, obj):
    """A cutter is any object with a shape, but the volume itself and what has no extent."""
    from .reference.cutters import SHAPELESS
    return obj != self.id_data and obj.type not in SHAPELESS


class MIDA_Cutter(bpy.types.PropertyGroup):
    """One object that cuts the volume (reference/cutters.py says what each setting does). Held on the
    volume object, not its data: Blender clears an Object's pointers to a removed object, not a
    Volume's (engine/envelope_data.py)."""
    object: PointerProperty(type=bpy.types.Object, name="Object", poll=_cutter_object_poll, update=_tag_owner,
                            description="The object whose shape cuts; its transform (keyframes, drivers) moves the cut")
    enabled: BoolProperty(name="Enabled", default=True, update=_tag_owner, description="Cut with this object")
    shape: EnumProperty(
        name="Shape", default='AUTO', update=_tag_owner,
        items=[('AUTO', "From Object", "An Empty's display (Cube: box, Sphere: sphere, Circle: cylinder, others: "
                "the plane of its X and Y axes), a flat mesh's plane, any other object's bounding box"),
               ('PLANE', "Plane", "A half-space: what lies below the plane (against its normal, local Z) is cut"),
               ('BOX', "Box", "The object's box (an Empty's display size)"),
               ('SPHERE', "Sphere", "The sphere (ellipsoid) in the object's box"),
               ('CYLINDER', "Cylinder", "The cylinder along local Z in the object's box")])
    invert: BoolProperty(name="Invert", default=False, update=_tag_owner,
                         description="Use everything outside the shape instead of its inside")
    action: EnumProperty(
        name="Action", default='HIDE', update=_tag_owner,
        items=[('HIDE', "Hide", "Hide the volume in the shape: cut it away"),
               ('INSIDE', "Inside Region", "Make the shape (part of) the inside region, drawn in the inside style")])
    combine: EnumProperty(
        name="Combine", default='UNION', update=_tag_owner,
        description="How the shape combines with the envelope's (or the labels') inside region, in list order",
        items=[('UNION', "Union", "Inside the envelope or the shape"),
               ('INTERSECT', "Intersect", "Inside both"),
               ('DIFFERENCE', "Difference", "Inside the envelope but not the shape")])
    cap: EnumProperty(
        name="Cap", default='NONE', update=_tag_owner,
        description="Draw the cut face with the data's values (where they are visible), opaque, shaded flat",
        items=[('NONE', "None", "No cap: look into the cut"),
               ('GREY', "Greyscale", "Greyscale over the cap's window and level; open below the window (air)"),
               ('RAMP', "Style Ramp", "The region style's colour ramp (greyscale where it has none)")])
    cap_level: FloatProperty(name="Level", default=500.0, soft_min=-1024.0, soft_max=4096.0, update=_tag_owner,
                             description="The grey cap's window centre, data units")
    cap_window: FloatProperty(name="Window", default=1000.0, min=1e-6, soft_max=4096.0, update=_tag_owner,
                              description="The grey cap's window width, data units")
    use_cut_normal: BoolProperty(
        name="Cut Surface Normal", default=True, update=_tag_owner,
        description="Shade the tissue next to the cut with the shape's own normal instead of the data's gradient: "
        "the cut wall reads as a surface, not as noise (consistent clipping)")


class MIDA_CutterSettings(bpy.types.PropertyGroup):
    cutters: CollectionProperty(type=MIDA_Cutter, name="Cutters", description="Objects that cut this volume")
    active: IntProperty(name="Active Cutter", default=0, min=0)


classes = (MIDA_Preferences, MIDA_TFRectangle, MIDA_RegionStyle, MIDA_Label, MIDA_Slice, MIDA_VolumeSettings, MIDA_ScreenStroke, MIDA_SceneSettings)

classes += (MIDA_Cutter, MIDA_CutterSettings)


def register():
    for cls in classes:
        bpy.utils.register_class(cls)
    bpy.types.Volume.mida = PointerProperty(type=MIDA_VolumeSettings)
    bpy.types.Scene.mida = PointerProperty(type=MIDA_SceneSettings)
    bpy.types.Object.mida_cut = PointerProperty(type=MIDA_CutterSettings)    # a volume object's cutters
    bpy.types.MetaBall.mida_envelope = BoolProperty(
        name="MIDA Envelope", description="The envelope of the volume its object is parented to",
        default=False, update=_tag_owner)
    bpy.app.handlers.load_post.append(_adopt_old_pointers)
    try:
        envelope_data.adopt_old_pointers()      # the file open while the add-on is enabled
    except AttributeError:
        pass                                    # Blender's start-up: no data yet, load_post follows


@bpy.app.handlers.persistent
def _adopt_old_pointers(*_args):
    envelope_data.adopt_old_pointers()


def unregister():
    if _adopt_old_pointers in bpy.app.handlers.load_post:
        bpy.app.handlers.load_post.remove(_adopt_old_pointers)
    del bpy.types.MetaBall.mida_envelope
    del bpy.types.Object.mida_cut
    del bpy.types.Scene.mida
    del bpy.types.Volume.mida
    for cls in reversed(classes):
        bpy.utils.unregister_class(cls)
