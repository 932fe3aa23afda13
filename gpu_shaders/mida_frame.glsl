/* Per volume pass uniforms (std140: vec4 and mat4 only). Packed by engine/frame.py. */
struct MidaFrame {
  mat4 ndc_to_world;
  mat4 world_to_index;
  vec4 view_z_row;    /* view-space z of a world point is dot(view_z_row, vec4(p, 1)) */
  vec4 dims;          /* voxel counts ni, nj, nk; w: maximum number of steps */
  vec4 march;         /* step (world units), opacity exponent, jitter on, frame */
  vec4 pixels;        /* rect offset x, y in the full frame; full width, height */
  vec4 cells;         /* macro-cell edge in voxels; cell counts along i, j, k */
  vec4 outside_range; /* low, high, 1 / (high - low) or 0 when invisible, gamma */
  vec4 outside_color; /* compensated base colour, opacity scale */
  vec4 inside_range;
  vec4 inside_color;
};
