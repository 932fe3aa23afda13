import bpy
style = bpy.context.mida_style

style.range_low = -400.0
style.range_high = 200.0
style.mode = 'dvr'
style.absorption = 2000.0
style.set_ramp(((0.0, 0.8, 0.55, 0.45, 0.0), (0.4, 0.8, 0.55, 0.45, 0.0), (0.55, 0.93, 0.7, 0.6, 0.7),
                (1.0, 0.98, 0.85, 0.78, 0.9)))
style.shade = True
style.light_source = 'HEADLIGHT'
style.ambient, style.diffuse, style.specular, style.shininess = 0.3, 0.7, 0.2, 16.0
style.gradient_opacity = 0.0
style.shadow_strength, style.ao_strength = 0.0, 0.0     # none (docs/looks.md)
