"""bpy-free envelope math: Blender's metaball field, its bake into a grid, the 2D screen envelope."""
