/* MIP (maximum intensity projection): the highest value of the range along the ray, composited
 * once at the end, under what the ray gathered in front (other regions' colour). Its own maximum
 * (acc.mip.peak), apart from MIDA's running maximum, whose ranges are other styles'. The numpy
 * twin is reference/modes/mip.py; the style is packed by modes/mip.py:
 *   range = (low, high, 1 / (high - low) or 0 when the range is empty, 0)
 *   color = (base colour, 0) */

/* MIP's per-ray state, acc.mip. */
struct MipState {
  float peak;                    /* the highest normalised value */
  vec3 peak_c;                   /* and its colour */
};

MipState mip_init()
{
  return MipState(0.0, vec3(0.0));
}

bool mip_sees(Style s, vec2 min_max)
{
  return interval_sees(s.range.xy, s.range.z, min_max);
}

bool mip_visible(Style s, float v)
{
  return interval_visible(s.range.xy, s.range.z, v);
}

float mip_accumulate(inout Composite acc, Style s, float v, Sample x)
{
  float f = (v - s.range.x) * s.range.z;
  if (f > acc.mip.peak) {
    acc.mip.peak = f;
    acc.mip.peak_c = f * s.color.rgb;
  }
  return f;
}

/* Composited under the rest: once A >= OPAQUE_ENOUGH it could add less than 1 - A. */
bool mip_stops_on_opacity(Style s)
{
  return true;
}

void mip_finish(inout Composite acc)
{
  acc.C += (1.0 - acc.A) * acc.mip.peak_c;
  acc.A += (1.0 - acc.A) * acc.mip.peak;
}
