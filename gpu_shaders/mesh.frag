/* Headlight Lambert of a scene mesh, premultiplied; with PEEL, only fragments behind the
 * previous layer (and in front of the opaque meshes) survive: one depth-peeling layer. */
void main()
{
#ifdef PEEL
  ivec2 texel = ivec2(gl_FragCoord.xy);
  if (gl_FragCoord.z <= texelFetch(prev_layer_depth, texel, 0).r + 1.0e-6 ||
      gl_FragCoord.z >= texelFetch(opaque_depth, texel, 0).r) {
    discard;
  }
#endif
  /* light from the eye: the view direction (eye.w = 0, orthographic) or the direction to it */
  vec3 to_eye = eye.w > 0.5 ? eye.xyz - world_pos : eye.xyz;
  float shade = 0.15 + 0.85 * abs(dot(normalize(world_nor), normalize(to_eye)));
  out_color = vec4(color.rgb * shade * color.a, color.a);
  out_depth = vec4(gl_FragCoord.z, 0.0, 0.0, 0.0);
}
