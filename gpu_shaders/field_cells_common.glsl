/* Texel range of the field that the trilinear samples of a macro cell can read, along one axis. */
ivec2 cell_texels(int cell, int axis)
{
  int lo = int(floor((float(cell) * cell_edge[axis] + 0.5) * texels_per_voxel[axis] - 0.5));
  int hi = int(ceil((float(cell + 1) * cell_edge[axis] + 0.5) * texels_per_voxel[axis] - 0.5));
  /* the outermost cells also hold the half voxel to the box face */
  if (cell == 0) {
    lo = 0;
  }
  if (cell >= cell_count[axis] - 1) {
    hi = field_size[axis] - 1;
  }
  return clamp(ivec2(lo, hi), 0, field_size[axis] - 1);
}
