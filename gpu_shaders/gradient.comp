/* The volume's gradient at its voxel centres (engine/volume_cache.py gradient_texture; twin
 * reference/shading.py voxel_gradients): central differences one voxel apart, the neighbour clamped
 * at the faces (v[i + 1] - v[i - 1]; v[1] - v[0] on the first voxel), index space, times 2^grid.w so
 * that RGBA16F holds any volume's (grid: the voxels along i, j, k, and that exponent, which alpha
 * keeps for march_common.glsl index_gradient). Invocation (x, y, z) is voxel (k, j, i). */

float voxel(ivec3 v)
{
  return texelFetch(volume_tex, clamp(v, ivec3(0), grid.zyx - 1), 0).r;
}

/* x rounded to the nearest half float, ties to even (numpy's float16, the twin's): stored exactly
 * whatever rounding the driver's conversion does (llvmpipe's image store truncates). */
vec3 nearest_half(vec3 x)
{
  ivec3 e;
  frexp(x, e);
  ivec3 q = max(e - 11, ivec3(-24));       /* the half float's spacing at x: 11 significant bits */
  return ldexp(roundEven(ldexp(x, -q)), q);
}

void main()
{
  ivec3 t = ivec3(gl_GlobalInvocationID);
  if (any(greaterThanEqual(t, grid.zyx))) {
    return;
  }
  vec3 g = vec3(voxel(t + ivec3(0, 0, 1)) - voxel(t - ivec3(0, 0, 1)),
                voxel(t + ivec3(0, 1, 0)) - voxel(t - ivec3(0, 1, 0)),
                voxel(t + ivec3(1, 0, 0)) - voxel(t - ivec3(1, 0, 0)));
  imageStore(gradient_img, t, vec4(nearest_half(ldexp(g, ivec3(grid.w))), float(grid.w)));
}
