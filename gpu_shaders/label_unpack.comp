/* The shown labels' union mask unpacked for the texture unit's trilinear filter (engine/volume_cache.py
 * label_mask_texture): voxel (i, j, k) is bit k % LABEL_BITS of bits_tex's texel (i, j, k / LABEL_BITS)
 * (volume/label_bits.py), written as 0 or 1 into an R16F texel, so that labels.glsl label_at reads its
 * trilinear interpolation in one fetch (LABEL_FILTERED). Invocation (x, y, z) is voxel (k, j, i). */

void main()
{
  ivec3 t = ivec3(gl_GlobalInvocationID);
  if (any(greaterThanEqual(t, grid.zyx))) {
    return;
  }
  uint bits = uint(texelFetch(bits_tex, ivec3(t.x / LABEL_BITS, t.y, t.z), 0).r);
  imageStore(mask_img, t, vec4(float((bits >> uint(t.x % LABEL_BITS)) & 1u), 0.0, 0.0, 0.0));
}
