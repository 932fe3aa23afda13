"""View3D > Sidebar > MIDA: the active volume, its grid, sampling and the two region styles."""

import bpy

from .. import modes
from . import histogram_images
from ..engine import envelope_data, snapshot, status
from ..operators.volume_ops import active_volume as _active_volume


class MidaPanel:
    """View3D > Sidebar > MIDA."""
    bl_space_type = 'VIEW_3D'
    bl_region_type = 'UI'
    bl_category = "MIDA"


class MidaSubPanel(MidaPanel):
    bl_parent_id = "MIDA_PT_volume"


class VolumeSubPanel(MidaSubPanel):
    """A sub-panel about the active volume, hidden without one."""

    @classmethod
    def poll(cls, context):
        return _active_volume(context) is not None


class MIDA_PT_volume(MidaPanel, bpy.types.Panel):
    bl_label = "MIDA Volume"

    def draw(self, context):
        layout = self.layout
        layout.use_property_split = True
        layout.use_property_decorate = True
        if context.scene.render.engine != 'MIDA':
            layout.label(text="Render engine is not MIDA", icon='INFO')
        layout.operator("mida.import_volume", text="Import Medical Volume", icon='IMPORT')
        obj = _active_volume(context)
        if obj is None:
            layout.label(text="Select a volume object", icon='OUTLINER_DATA_VOLUME')
            return
        volume = obj.data
        settings = volume.mida
        layout.prop(volume, "filepath", text="File")
        if settings.modality or settings.units:
            layout.label(text=" ".join(filter(None, (settings.modality, settings.units and f"({settings.units})"))),
                         icon='INFO')
        layout.prop_search(settings, "grid_name", volume, "grids", text="Grid")
        layout.prop(settings, "sample_rate")
        layout.prop(context.scene.mida, "texture_format")
        layout.prop(context.scene.mida, "use_jitter")
        row = layout.row(align=True)
        # without jitter every sample is the same frame, unless a style's mode is Monte Carlo (Cinematic)
        row.active = modes.takes_samples((settings.outside, settings.inside), context.scene.mida.use_jitter)
        row.prop(context.scene.mida, "render_samples", text="Render Samples")
        row.prop(context.scene.mida, "viewport_samples", text="Viewport")
        _draw_message(layout, status.note_for(obj.name), 'INFO')
        error = status.error_for(obj.name)
        if error:
            box = layout.box()
            box.alert = True
            _draw_message(box, error, 'ERROR')
        if not snapshot.ranges_chosen(volume):
            layout.label(text="Ranges: automatic (histogram)", icon='INFO')
        row = layout.row(align=True)
        row.operator("mida.range_from_histogram", icon='SEQ_HISTOGRAM')
        row.operator("mida.frame_volume", text="Frame", icon='ZOOM_SELECTED')


def _draw_message(layout, text, icon):
    """A message wrapped to the sidebar's width, the icon on its first line."""
    for number, line in enumerate(_wrap(text, 48)):
        layout.label(text=line, icon=icon if number == 0 else 'BLANK1')


def _wrap(text, width):
    words, lines, line = text.split(), [], ""
    for word in words:
        if line and len(line) + 1 + len(word) > width:
            lines.append(line)
            line = word
        else:
            line = f"{line} {word}".strip()
    return lines + ([line] if line else [])


def _draw_style(layout, style):
    layout.use_property_split = True
    layout.use_property_decorate = True
    row = layout.row(align=True)
    # the window presets act on this style (operators/window_presets.py)
    row.context_pointer_set("mida_style", style)
    row.menu("MIDA_MT_window_presets", text=bpy.types.MIDA_MT_window_presets.bl_label)
    row.operator("mida.window_preset_add", text="", icon='ADD')
    row.operator("mida.window_preset_add", text="", icon='REMOVE').remove_active = True
    layout.prop(style, "mode")
    modes.draw_style(layout, style)      # the mode's rows and its capabilities' (modes/<mode>.py)
    if modes.of_style(style).lut2d:
        # under the rectangles' list: the data in the 2D TF's axes, the rectangles laid over it
        histogram_images.draw_value_gradient_histogram(layout, style)


class MIDA_UL_tf_rectangles(bpy.types.UIList):
    """The rectangles of a style's 2D transfer function: colour, value and gradient spans."""

    def draw_item(self, context, layout, data, item, icon, active_data, active_propname, index):
        row = layout.row(align=True)
        row.prop(item, "color", text="")
        row.prop(item, "value_low", text="")
        row.prop(item, "value_high", text="")
        row.prop(item, "gradient_low", text="")
        row.prop(item, "gradient_high", text="")


class _StylePanel(VolumeSubPanel):
    region = ""

    def draw(self, context):
        settings = context.object.data.mida
        _draw_style(self.layout, getattr(settings, self.region))


class MIDA_PT_outside(_StylePanel, bpy.types.Panel):
    bl_label = "Outside Style"
    region = "outside"

    def draw_header_preset(self, context):
        self.layout.operator("mida.copy_style", text="", icon='UV_SYNC_SELECT').action = 'SWAP'


class MIDA_PT_inside(_StylePanel, bpy.types.Panel):
    bl_label = "Inside Style"
    bl_options = {'DEFAULT_CLOSED'}
    region = "inside"

    def draw(self, context):
        row = self.layout.row(align=True)
        row.operator("mida.copy_style", text="From Outside").action = 'OUTSIDE_TO_INSIDE'
        row.operator("mida.copy_style", text="To Outside").action = 'INSIDE_TO_OUTSIDE'
        super().draw(context)


class MIDA_PT_envelope(VolumeSubPanel, bpy.types.Panel):
    bl_label = "Envelope"

    def draw(self, context):
        layout = self.layout
        layout.use_property_split = True
        settings = context.object.data.mida
        env = envelope_data.envelope_of(context.object)
        if env is None:
            layout.operator("mida.envelope_add", icon='ADD')
            layout.prop(settings, "envelope_consistent_normals")     # the 2D envelope's walls too
            return
        layout.label(text=env.name, icon='OUTLINER_OB_META')
        layout.label(text=f"{len(env.data.elements)} elements, threshold {env.data.threshold:.2f}",
                     icon='META_BALL')
        layout.prop(settings, "envelope_color", text="Surface Color")
        layout.prop(settings, "envelope_opacity", text="Surface Opacity", slider=True)
        layout.prop(settings, "envelope_consistent_normals")
        layout.prop(settings, "envelope_resolution")
        row = layout.row(align=True)
        row.operator("mida.frame_envelope", icon='ZOOM_SELECTED')
        row.operator("mida.envelope_clear", icon='TRASH')


class MIDA_PT_screen_envelope(MidaSubPanel, bpy.types.Panel):
    bl_label = "2D Envelope"
    bl_options = {'DEFAULT_CLOSED'}

    def draw(self, context):
        layout = self.layout
        layout.use_property_split = True
        settings = context.scene.mida
        layout.label(text=f"{len(settings.screen_strokes)} strokes (camera view and renders)")
        layout.prop(settings, "show_envelope_edges")
        layout.prop(settings, "screen_color", text="Color")
        layout.prop(settings, "screen_opacity", text="Opacity", slider=True)
        layout.prop(settings, "screen_threshold", text="Threshold")
        layout.operator("mida.screen_envelope_clear", icon='TRASH')


classes = (MIDA_UL_tf_rectangles, MIDA_PT_volume, MIDA_PT_outside, MIDA_PT_inside, MIDA_PT_envelope, MIDA_PT_screen_envelope)

_register_classes, _unregister_classes = bpy.utils.register_classes_factory(classes)


def register():
    _register_classes()
    histogram_images.register()


def unregister():
    histogram_images.unregister()
    _unregister_classes()
