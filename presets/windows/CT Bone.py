import bpy
style = bpy.context.mida_style

style.range_low = 250.0
style.range_high = 2000.0
