/* Pass 1 of the field's macro-cell min/max: for one field plane i and one cell column (j, k),
 * the min/max over the cell's j and k texel ranges. Two passes keep each invocation's loops
 * short (llvmpipe caps the loop iterations of one invocation at 65535). */
void main()
{
  ivec3 id = ivec3(gl_GlobalInvocationID) + first.xyz;   /* field plane i, cell j, cell k */
  if (any(greaterThan(id, last.xyz)) || id.x >= field_size.x || id.y >= cell_count.y || id.z >= cell_count.z) {
    return;
  }
  ivec2 rj = cell_texels(id.y, 1);
  ivec2 rk = cell_texels(id.z, 2);
  float vmin = 1.0e30, vmax = -1.0e30;
  for (int j = rj.x; j <= rj.y; j++) {
    for (int k = rk.x; k <= rk.y; k++) {
      float v = imageLoad(field_img, ivec3(k, j, id.x)).r;
      vmin = min(vmin, v);
      vmax = max(vmax, v);
    }
  }
  imageStore(planes_img, id.zyx, vec4(vmin, vmax, 0.0, 0.0));
}
