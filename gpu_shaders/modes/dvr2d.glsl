/* DVR with a 2D transfer function (value x gradient magnitude; Kniss et al. 2002): colour and
 * opacity from the pass's 2D lookup texture (its region's half: value over the range along x, the
 * gradient magnitude in fractions of the range per voxel, 0 .. TF2D_GRADIENT_MAX, along y), opacity
 * as absorption per unit length as in dvr.glsl. The numpy twin is reference/modes/dvr2d.py; the
 * style is packed by modes/dvr2d.py:
 *   range = (low, high, 1 / (high - low) or 0 when nothing can be drawn, mu per world unit)
 *   color = (lowest and highest value a primitive with opacity > 0 covers (hull), 0, 0)
 *   lighting, shading: its shading capability's (lighting.x: shaded, lighting.z: scene lights)
 * It keeps no per-ray state and has no finish. */

bool dvr2d_sees(Style s, vec2 min_max)
{
  return interval_sees(s.color.xy, s.range.z, min_max);
}

bool dvr2d_visible(Style s, float v)
{
  return interval_visible(s.color.xy, s.range.z, v);
}

/* Bilinear between texel centres, read by hand (the twin interpolates the same way). */
vec4 dvr2d_lookup(Style s, float f, float gradient)
{
  vec2 x = vec2(clamp(f, 0.0, 1.0), clamp(gradient / TF2D_GRADIENT_MAX, 0.0, 1.0)) * float(TF2D_SIZE - 1);
  ivec2 i = min(ivec2(x), ivec2(TF2D_SIZE - 2));
  vec2 w = x - vec2(i);
  int row = s.lut_row * TF2D_SIZE;
  vec4 a = texelFetch(tf2d_tex, ivec2(i.x, row + i.y), 0);
  vec4 b = texelFetch(tf2d_tex, ivec2(i.x + 1, row + i.y), 0);
  vec4 c = texelFetch(tf2d_tex, ivec2(i.x, row + i.y + 1), 0);
  vec4 d = texelFetch(tf2d_tex, ivec2(i.x + 1, row + i.y + 1), 0);
  return mix(mix(a, b, w.x), mix(c, d, w.x), w.y);
}

float dvr2d_accumulate(inout Composite acc, Style s, float v, Sample x)
{
  vec3 g = index_gradient(x.p);
  vec4 rgba = dvr2d_lookup(s, (v - s.range.x) * s.range.z, 0.5 * length(g) * s.range.z);
  vec3 c = rgba.rgb;
  if (s.lighting.x > 0.5) {
    c = light_sample(s, c, world_normal(g), x.origin + x.t * x.dir, x.dir);
  }
  float a = 1.0 - exp(-s.range.w * rgba.a * x.step);
  composite_sample(acc, c, a);
  return a;
}

bool dvr2d_stops_on_opacity(Style s)
{
  return true;
}
