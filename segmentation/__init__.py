"""bpy-free segmentation: grow a labelled region from a seed (grow.py), restricted to a value
range and the envelope (envelope_mask), extract its surface as a mesh (surface.py), and keep
it as a label mask in a .vdb (label_io.py)."""
