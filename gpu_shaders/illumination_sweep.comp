/* One slice of a light's transmittance sweep (engine/illumination.py; twin reference/illumination.py
 * shadow_sweep): the slices of the illumination grid along an axis are visited from the light's side,
 * one dispatch each; a texel's transmittance is what reaches it from the light, read where the ray to
 * the light meets the previous slice (bilinear over that slice's texels, what lies outside the grid
 * lets everything through) times that slice's own extinction over the segment: T = T' exp(-sigma' ds).
 * A texel's own medium is not in its T (a surface facing the light is lit). Soft shadows: the read is
 * the mean of five taps, the centre and four at the penumbra's growth per slice (the light's angle or
 * size) along the slice's axes. The light's channel of light_img is written, the others kept.
 * Invocation (x, y) is texel (u, v) of the slice: u, v the other two axes in order. */

float channel_of(vec4 texel)
{
  return texel[grid.w];
}

/* What a texel of the previous slice passes on: its transmittance times its own segment's. */
float passed(ivec3 t, float ds)
{
  if (any(lessThan(t, ivec3(0))) || any(greaterThanEqual(t, grid.xyz))) {
    return 1.0;
  }
  return channel_of(imageLoad(light_img, t.zyx)) * exp(-imageLoad(extinction_img, t.zyx).r * ds);
}

/* Bilinear over the previous slice at the point q (index order; q[axis] is that slice's). */
float previous_at(vec3 q, int axis, ivec2 uv_axes, float ds)
{
  vec2 uv = vec2(q[uv_axes.x], q[uv_axes.y]);
  vec2 base = floor(uv);
  vec2 w = uv - base;
  ivec3 t = ivec3(0);
  t[axis] = slice.y - slice.z;
  float value = 0.0;
  for (int c = 0; c < 4; c++) {
    ivec2 o = ivec2(c & 1, c >> 1);
    t[uv_axes.x] = int(base.x) + o.x;
    t[uv_axes.y] = int(base.y) + o.y;
    value += (o.x == 1 ? w.x : 1.0 - w.x) * (o.y == 1 ? w.y : 1.0 - w.y) * passed(t, ds);
  }
  return value;
}

void main()
{
  int axis = slice.x;
  ivec2 uv_axes = axis == 0 ? ivec2(1, 2) : (axis == 1 ? ivec2(0, 2) : ivec2(0, 1));
  ivec3 t = ivec3(0);
  t[axis] = slice.y;
  t[uv_axes.x] = int(gl_GlobalInvocationID.x);
  t[uv_axes.y] = int(gl_GlobalInvocationID.y);
  if (t[uv_axes.x] >= grid[uv_axes.x] || t[uv_axes.y] >= grid[uv_axes.y]) {
    return;
  }
  vec3 q = vec3(t);
  float transmittance = 1.0;
  vec3 to_light = light.xyz;                      /* sun: one slice towards it */
  bool reaches = slice.w == 0;                    /* not the first slice */
  float spread = soft.x;                          /* sun: tan of its half angle */
  if (light.w > 0.5) {                            /* point: the light's texel position */
    vec3 w = light.xyz - q;
    float along = w[axis] * float(-slice.z);      /* slices between the texel and the light */
    reaches = reaches && along >= 1.0;
    to_light = w / max(abs(w[axis]), 1.0e-6);
    spread = soft.x / max(length(to_world * w), 1.0e-12);   /* its radius over the distance */
  }
  if (reaches) {
    vec3 q_prev = q + to_light;
    float ds = length(to_world * to_light);
    float r = spread * length(to_light);          /* the penumbra's growth over one slice, texels */
    transmittance = previous_at(q_prev, axis, uv_axes, ds);
    if (soft.x > 0.0) {
      vec3 du = vec3(0.0), dv = vec3(0.0);
      du[uv_axes.x] = r;
      dv[uv_axes.y] = r;
      transmittance = (transmittance + previous_at(q_prev + du, axis, uv_axes, ds) +
                       previous_at(q_prev - du, axis, uv_axes, ds) + previous_at(q_prev + dv, axis, uv_axes, ds) +
                       previous_at(q_prev - dv, axis, uv_axes, ds)) * 0.2;
    }
  }
  vec4 texel = imageLoad(light_img, t.zyx);
  texel[grid.w] = transmittance;
  imageStore(light_img, t.zyx, texel);
}
