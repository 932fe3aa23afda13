import bpy
style = bpy.context.mida_style

style.range_low = 250.0
style.range_high = 2000.0
style.mode = 'dvr'
style.absorption = 3000.0
style.set_ramp(((0.0, 0.9, 0.8, 0.65, 0.0), (0.06, 0.9, 0.8, 0.65, 0.0), (0.2, 0.95, 0.88, 0.75, 0.6),
                (1.0, 1.0, 0.98, 0.94, 1.0)))
style.shade = True
style.light_source = 'HEADLIGHT'
style.ambient, style.diffuse, style.specular, style.shininess = 0.3, 0.75, 0.35, 32.0
style.gradient_opacity = 0.0
# ambient occlusion (12 mm at the importer's 0.001 units per mm): depth between ribs and spine (docs/looks.md)
style.shadow_strength, style.ao_strength, style.ao_radius = 0.0, 1.0, 0.012
