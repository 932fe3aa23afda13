import bpy
style = bpy.context.mida_style

style.range_low = -400.0
style.range_high = 200.0
