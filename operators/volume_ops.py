"""Operators on the active volume's MIDA settings."""

import bpy
from bpy.props import EnumProperty, StringProperty

from .. import modes
from ..engine.ranges import set_ranges_from_histogram


def active_volume(context):
    obj = context.object
    return obj if obj is not None and obj.type == 'VOLUME' else None


class VolumeOperator:
    """An undoable operator on the active volume, available when a volume is active."""
    bl_options = {'REGISTER', 'UNDO'}

    @classmethod
    def poll(cls, context):
        return active_volume(context) is not None


class MIDA_OT_range_from_histogram(VolumeOperator, bpy.types.Operator):
    """Set the visible range of both regions from the data's histogram (2nd to 99.5th percentile)"""
    bl_idname = "mida.range_from_histogram"
    bl_label = "Range from Histogram"

    def execute(self, context):
        error = set_ranges_from_histogram(active_volume(context).data)
        if error:
            self.report({'ERROR'}, error)
            return {'CANCELLED'}
        return {'FINISHED'}


class MIDA_OT_copy_style(VolumeOperator, bpy.types.Operator):
    """Copy one region's style to the other, or swap them"""
    bl_idname = "mida.copy_style"
    bl_label = "Copy Style"

    action: EnumProperty(items=[
        ('OUTSIDE_TO_INSIDE', "Outside to Inside", "Copy the outside style to the inside"),
        ('INSIDE_TO_OUTSIDE', "Inside to Outside", "Copy the inside style to the outside"),
        ('SWAP', "Swap", "Exchange the two styles"),
    ])

    def execute(self, context):
        settings = active_volume(context).data.mida
        outside, inside = settings.outside.values(), settings.inside.values()
        if self.action in {'OUTSIDE_TO_INSIDE', 'SWAP'}:
            settings.inside.set_values(outside)
        if self.action in {'INSIDE_TO_OUTSIDE', 'SWAP'}:
            settings.outside.set_values(inside)
        return {'FINISHED'}


def new_style_ramp(style, name="MIDA Ramp"):
    """Give a region style a colour ramp texture of its own, starting as the ramp it draws without one
    (the base colour from transparent at the range's low end to opaque at its high end); returns it."""
    texture = bpy.data.textures.new(name, type='BLEND')
    texture.use_color_ramp = True
    elements = texture.color_ramp.elements
    r, g, b = style.base_color
    elements[0].position, elements[0].color = 0.0, (r, g, b, 0.0)
    elements[1].position, elements[1].color = 1.0, (r, g, b, 1.0)
    style.ramp = texture
    if modes.of_style(style).ramp_optional:     # switch the new ramp on where the mode has a switch
        style.use_ramp = True
    return texture


class StyleOperand:
    """The region style an operator works on: the panel's (context.mida_style), or the named
    volume's (or the active object's) region style for scripts."""
    volume: StringProperty(name="Volume", description="Volume datablock; empty: the panel's style or the "
                           "active object's volume")
    region: EnumProperty(name="Region", items=[('OUTSIDE', "Outside", ""), ('INSIDE', "Inside", "")])

    def target_style(self, context):
        """The style, or None after reporting the error."""
        style = getattr(context, "mida_style", None)
        if style is None or self.volume:
            volume = bpy.data.volumes.get(self.volume) if self.volume else None
            if volume is None and not self.volume and active_volume(context) is not None:
                volume = active_volume(context).data
            if volume is None:
                self.report({'ERROR'}, f"no volume {self.volume!r}" if self.volume else "no active volume")
                return None
            style = getattr(volume.mida, self.region.lower())
        return style


class MIDA_OT_style_ramp_new(StyleOperand, bpy.types.Operator):
    """Give this style a colour ramp (transfer function: colour and opacity over its range)"""
    bl_idname = "mida.style_ramp_new"
    bl_label = "New Color Ramp"
    bl_options = {'REGISTER', 'UNDO'}

    def execute(self, context):
        style = self.target_style(context)
        if style is None:
            return {'CANCELLED'}
        new_style_ramp(style, f"MIDA Ramp {style.id_data.name} {style.path_from_id().rsplit('.', 1)[-1]}")
        return {'FINISHED'}


def add_tf_rectangle(style, value_low=None, value_high=None, gradient_low=0.0, gradient_high=1.0,
                     color=(1.0, 0.9, 0.8, 0.5)):
    """Add a 2D TF rectangle to a style (default: the middle third of its range, every gradient)."""
    width = style.range_high - style.range_low
    rect = style.tf2d.add()
    rect.name = f"Rectangle {len(style.tf2d)}"
    rect.value_low = style.range_low + width / 3 if value_low is None else value_low
    rect.value_high = style.range_low + 2 * width / 3 if value_high is None else value_high
    rect.gradient_low, rect.gradient_high, rect.color = gradient_low, gradient_high, color
    style.tf2d_index = len(style.tf2d) - 1
    style.id_data.update_tag()
    return rect


class MIDA_OT_tf_rectangle_add(StyleOperand, bpy.types.Operator):
    """Add a rectangle to the style's 2D transfer function"""
    bl_idname = "mida.tf_rectangle_add"
    bl_label = "Add Rectangle"
    bl_options = {'REGISTER', 'UNDO'}

    def execute(self, context):
        style = self.target_style(context)
        if style is None:
            return {'CANCELLED'}
        add_tf_rectangle(style)
        return {'FINISHED'}


class MIDA_OT_tf_rectangle_remove(StyleOperand, bpy.types.Operator):
    """Remove the active rectangle of the style's 2D transfer function"""
    bl_idname = "mida.tf_rectangle_remove"
    bl_label = "Remove Rectangle"
    bl_options = {'REGISTER', 'UNDO'}

    def execute(self, context):
        style = self.target_style(context)
        if style is None:
            return {'CANCELLED'}
        if not len(style.tf2d):
            self.report({'ERROR'}, "the 2D transfer function has no rectangle")
            return {'CANCELLED'}
        style.tf2d.remove(min(style.tf2d_index, len(style.tf2d) - 1))
        style.tf2d_index = max(0, min(style.tf2d_index, len(style.tf2d) - 1))
        style.id_data.update_tag()
        return {'FINISHED'}


classes = (MIDA_OT_range_from_histogram, MIDA_OT_copy_style, MIDA_OT_style_ramp_new, MIDA_OT_tf_rectangle_add,
           MIDA_OT_tf_rectangle_remove)

register, unregister = bpy.utils.register_classes_factory(classes)
