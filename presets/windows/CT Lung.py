import bpy
style = bpy.context.mida_style

style.range_low = -950.0
style.range_high = -400.0
style.mode = 'dvr'
style.absorption = 400.0
style.set_ramp(((0.0, 0.85, 0.6, 0.6, 0.0), (0.15, 0.85, 0.6, 0.6, 0.05), (0.6, 0.95, 0.75, 0.75, 0.2),
                (1.0, 1.0, 0.9, 0.9, 0.6)))
style.shade = True
style.light_source = 'HEADLIGHT'
style.ambient, style.diffuse, style.specular, style.shininess = 0.35, 0.65, 0.15, 16.0
style.gradient_opacity = 0.5
style.shadow_strength, style.ao_strength = 0.0, 0.0     # none (docs/looks.md)
