import bpy
style = bpy.context.mida_style

style.range_low = 150.0
style.range_high = 600.0
