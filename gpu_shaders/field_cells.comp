/* Min and max of the baked field over the texels a macro cell's trilinear samples can read. */
void main()
{
  ivec3 cell = ivec3(gl_GlobalInvocationID);
  if (any(greaterThanEqual(cell, cell_count.xyz))) {
    return;
  }
  ivec3 lo = ivec3(floor((vec3(cell) * cell_size.x + 0.5) * scale.xyz - 0.5));
  ivec3 hi = ivec3(ceil((vec3(cell + 1) * cell_size.x + 0.5) * scale.xyz - 0.5));
  /* the outermost cells also hold the half voxel to the box face */
  lo = mix(lo, ivec3(0), lessThanEqual(cell, ivec3(0)));
  hi = mix(hi, field_size.xyz - 1, greaterThanEqual(cell, cell_count.xyz - 1));
  lo = clamp(lo, ivec3(0), field_size.xyz - 1);
  hi = clamp(hi, ivec3(0), field_size.xyz - 1);
  float vmin = 1.0e30, vmax = -1.0e30;
  for (int i = lo.x; i <= hi.x; i++) {
    for (int j = lo.y; j <= hi.y; j++) {
      for (int k = lo.z; k <= hi.z; k++) {
        float v = imageLoad(field_img, ivec3(k, j, i)).r;
        vmin = min(vmin, v);
        vmax = max(vmax, v);
      }
    }
  }
  imageStore(cells_img, cell.zyx, vec4(vmin, vmax, 0.0, 0.0));
}
