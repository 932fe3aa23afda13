import bpy
style = bpy.context.mida_style

style.range_low = 150.0
style.range_high = 600.0
style.mode = 'dvr'
style.absorption = 2500.0
style.set_ramp(((0.0, 0.7, 0.1, 0.1, 0.0), (0.1, 0.7, 0.1, 0.1, 0.0), (0.3, 0.85, 0.2, 0.15, 0.8),
                (1.0, 1.0, 0.85, 0.8, 1.0)))
style.shade = True
style.light_source = 'HEADLIGHT'
style.ambient, style.diffuse, style.specular, style.shininess = 0.3, 0.7, 0.5, 48.0
style.gradient_opacity = 0.0
style.shadow_strength, style.ao_strength = 0.0, 0.0     # none (docs/looks.md)
