import bpy
style = bpy.context.mida_style

# MR intensities have no fixed scale: the range stays as it is (the histogram default, or the user's)
style.mode = 'mida'
style.gamma = -0.6
style.opacity = 0.5
style.base_color = (0.95, 0.62, 0.52)
style.use_ramp = False
style.shade = True
style.light_source = 'HEADLIGHT'
style.ambient, style.diffuse, style.specular, style.shininess = 0.35, 0.7, 0.15, 16.0
style.gradient_opacity = 0.0
style.shadow_strength, style.ao_strength = 0.0, 0.0     # none (docs/looks.md)
