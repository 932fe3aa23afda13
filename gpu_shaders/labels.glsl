/* Labels as the inside region (WITH_LABELS; volume.mida.region_source 'LABELS'): a sample is inside
 * where the union of the shown labels' masks is set, `mask > 0.5` at the nearest voxel (texelFetch:
 * the same voxel the numpy twin, reference/mida.py Regions, reads), or inside the 2D screen
 * envelope. label_tex is that mask over the volume's index space, LABEL_BITS voxels a texel along k
 * (volume/label_bits.py, R32F texels holding the bits' sum), label_cells_tex its
 * macro cells' [min, max] (volume/macro.py): a cell is wholly inside, wholly outside, or straddles
 * the label's boundary, and only a straddling cell's samples look the mask up (the 3D envelope's
 * PER_SAMPLE_REGIONS, with the mask in place of the field). */

#ifdef WITH_LABELS
bool label_at(vec3 p)
{
  ivec3 v = ivec3(floor(clamp(p, vec3(0.0), frame.dims.xyz - 1.0) + 0.5));
  uint bits = uint(texelFetch(label_tex, ivec3(v.z / LABEL_BITS, v.y, v.x), 0).r);
  return ((bits >> uint(v.z % LABEL_BITS)) & 1u) != 0u;
}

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
