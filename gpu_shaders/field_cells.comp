/* Pass 2 of the field's macro-cell min/max: reduce pass 1's planes over the cell's i range. */
void main()
{
  ivec3 cell = ivec3(gl_GlobalInvocationID) + first.xyz;
  if (any(greaterThan(cell, last.xyz)) || any(greaterThanEqual(cell, cell_count.xyz))) {
    return;
  }
  ivec2 ri = cell_texels(cell.x, 0);
  float vmin = 1.0e30, vmax = -1.0e30;
  for (int i = ri.x; i <= ri.y; i++) {
    vec2 v = imageLoad(planes_img, ivec3(cell.z, cell.y, i)).rg;
    vmin = min(vmin, v.x);
    vmax = max(vmax, v.y);
  }
  imageStore(cells_img, cell.zyx, vec4(vmin, vmax, 0.0, 0.0));
}
