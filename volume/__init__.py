"""bpy-free volume data: VDB reading and writing, value statistics."""
