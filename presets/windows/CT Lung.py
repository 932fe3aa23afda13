import bpy
style = bpy.context.mida_style

style.range_low = -950.0
style.range_high = -400.0
