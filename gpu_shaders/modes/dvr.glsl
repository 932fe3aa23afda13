/* DVR with a 1D transfer function: the style's colour ramp (colour and opacity over its range,
 * the pass's lookup texture row, ramp_at) and front-to-back compositing, opacity as absorption
 * per unit length: a = 1 - exp(-mu ramp_opacity step), so a slab of constant value and thickness L
 * lets exp(-mu opacity L) through whatever the voxel size and the sampling rate. The numpy twin is
 * reference/modes/dvr.py; the style is packed by modes/dvr.py:
 *   range = (low, high, 1 / (high - low) or 0 when the range is empty, mu per world unit)
 *   color = (lowest and highest value where the ramp's opacity may be > 0 (hull), 0, 0)
 *   lighting, shading: its shading capability's (march_common.glsl shade_sample)
 * It keeps no per-ray state and has no finish. */

bool dvr_sees(Style s, vec2 min_max)
{
  return interval_sees(s.color.xy, s.range.z, min_max);
}

bool dvr_visible(Style s, float v)
{
  return interval_visible(s.color.xy, s.range.z, v);
}

float dvr_accumulate(inout Composite acc, Style s, float v, Sample x)
{
  vec4 rgba = ramp_at(s, (v - s.range.x) * s.range.z);
  float alpha_factor = 1.0;
  rgba.rgb = shade_sample(s, x, rgba.rgb, alpha_factor);
  float a = 1.0 - exp(-s.range.w * rgba.a * alpha_factor * x.step);
  composite_sample(acc, rgba.rgb, a);
  return a;
}

bool dvr_stops_on_opacity(Style s)
{
  return true;
}
