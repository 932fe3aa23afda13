import bpy
style = bpy.context.mida_style

style.range_low = -160.0
style.range_high = 240.0
