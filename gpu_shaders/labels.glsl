/* Labels as the inside region (WITH_LABELS; volume.mida.region_source 'LABELS'): a sample is inside
 * where the union of the shown labels' masks, interpolated trilinearly, exceeds 0.5 (its 0.5
 * isosurface: a smooth boundary half-way between set and clear voxels, not the nearest voxel's
 * staircase; the numpy twin is reference/labels.py union_lookup), or inside the 2D screen envelope.
 * label_tex is that mask over the volume's index space, LABEL_BITS voxels a texel along k
 * (volume/label_bits.py, R32F texels holding the bits' sum), or with LABEL_FILTERED unpacked to a
 * voxel a texel (where that fits: engine/volume_cache.py label_mask_texture), label_cells_tex its
 * macro cells' [min, max] (volume/macro.py, the voxels a sample of the cell reads): a cell is wholly
 * inside, wholly outside, or straddles the label's boundary, and only a straddling cell's samples look
 * the mask up (the 3D envelope's PER_SAMPLE_REGIONS, with the mask in place of the field). */

#ifdef WITH_LABELS
#ifdef LABEL_FILTERED
/* The mask's trilinear interpolation at p > 0.5: label_tex is the mask unpacked to 0 or 1 a voxel
 * (R16F, engine/volume_cache.py label_mask_texture), which the texture unit interpolates in float, as
 * below by hand; one fetch a sample. */
bool label_at(vec3 p)
{
  vec3 n = frame.dims.xyz;
  return textureLod(label_tex, ((clamp(p, vec3(0.0), n - 1.0) + 0.5) / n).zyx, 0.0).r > 0.5;
}
#else
/* The mask's trilinear interpolation at p (march_common.glsl voxel_cell) > 0.5: the corners in the
 * order c = 4 di + 2 dj + dk, their weights summed as corner_weight gives them; the two corners along
 * k of a column share a texel but where k crosses a texel boundary (one fetch a column, not two). */
bool label_at(vec3 p)
{
  ivec3 lo, hi;
  vec3 f;
  voxel_cell(p, lo, hi, f);
  int t_lo = lo.z / LABEL_BITS;
  int t_hi = hi.z / LABEL_BITS;
  uint s_lo = uint(lo.z % LABEL_BITS);
  uint s_hi = uint(hi.z % LABEL_BITS);
  float sum = 0.0;
  for (int column = 0; column < 4; column++) {
    int c = 2 * column;                         /* its corners c (k low) and c + 1 (k high) */
    ivec3 v = corner_voxel(lo, hi, c);
    uint low = uint(texelFetch(label_tex, ivec3(t_lo, v.y, v.x), 0).r);
    uint high = t_hi == t_lo ? low : uint(texelFetch(label_tex, ivec3(t_hi, v.y, v.x), 0).r);
    sum += ((low >> s_lo) & 1u) != 0u ? corner_weight(f, c) : 0.0;
    sum += ((high >> s_hi) & 1u) != 0u ? corner_weight(f, c + 1) : 0.0;
  }
  return sum > 0.5;
}
#endif

/* OUTSIDE, INSIDE, or STRADDLE where the cell holds voxels on both sides of the label's boundary. */
int label_cell_region(ivec3 cell, bool in_screen_envelope)
{
  if (in_screen_envelope) {
    return INSIDE;
  }
  vec2 mask_range = texelFetch(label_cells_tex, cell.zyx, 0).rg;
  return mask_range.x > 0.5 ? INSIDE : (mask_range.y <= 0.5 ? OUTSIDE : STRADDLE);
}

bool label_sample_inside(int region, vec3 p)
{
  return region == INSIDE || (region == STRADDLE && label_at(p));
}
#endif
