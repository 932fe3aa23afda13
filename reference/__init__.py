"""bpy-free numpy reference renderer: the executable specification of the shaders."""
