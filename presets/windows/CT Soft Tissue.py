import bpy
style = bpy.context.mida_style

style.range_low = -160.0
style.range_high = 240.0
style.mode = 'mida'
style.gamma = -0.3
style.opacity = 0.6
style.base_color = (0.95, 0.7, 0.6)
style.use_ramp = False
style.shade = True
style.light_source = 'HEADLIGHT'
style.ambient, style.diffuse, style.specular, style.shininess = 0.4, 0.6, 0.1, 16.0
style.gradient_opacity = 0.0
style.shadow_strength, style.ao_strength = 0.0, 0.0     # none (docs/looks.md)
