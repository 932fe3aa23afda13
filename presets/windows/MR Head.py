import bpy
style = bpy.context.mida_style

# MR intensities have no fixed scale: the range stays as it is; the ramp's lower third is transparent
# (background noise and the darkest tissue), skin and fat above it
style.mode = 'dvr'
style.absorption = 1500.0
style.set_ramp(((0.0, 0.8, 0.55, 0.45, 0.0), (0.25, 0.8, 0.55, 0.45, 0.0), (0.45, 0.92, 0.7, 0.6, 0.6),
                (1.0, 0.98, 0.88, 0.8, 0.9)))
style.shade = True
style.light_source = 'HEADLIGHT'
style.ambient, style.diffuse, style.specular, style.shininess = 0.3, 0.7, 0.2, 16.0
style.gradient_opacity = 0.0
style.shadow_strength, style.ao_strength = 0.0, 0.0     # none (docs/looks.md)
