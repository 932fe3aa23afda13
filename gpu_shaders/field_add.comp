/* Adds one metaball element's term to the baked field, over the texel box it can reach. */
void main()
{
  ivec3 t = ivec3(gl_GlobalInvocationID) + box_lo.xyz;
  if (any(greaterThan(t, box_hi.xyz))) {
    return;
  }
  vec3 q = (texel_to_local * vec4(vec3(t), 1.0)).xyz;
  float add = element_term(q, params.x, params.y, int(params.z), size.xyz);
  ivec3 at = t.zyx;
  imageStore(field_img, at, vec4(imageLoad(field_img, at).r + add));
}
