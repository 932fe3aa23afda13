/* MinIP (minimum intensity projection): the lowest value of the range along the ray (airways,
 * vessels in contrast CT), composited once at the end, opaque, under what the ray gathered in
 * front. The numpy twin is reference/modes/minip.py; the style is packed by modes/minip.py:
 *   range = (low, high, 1 / (high - low) or 0 when the range is empty, 0)
 *   color = (base colour, 1) */

/* MinIP's per-ray state, acc.minip. */
struct MinipState {
  float fmin;                    /* the lowest normalised value, 2 until one */
  vec3 min_c;                    /* and its colour */
};

MinipState minip_init()
{
  return MinipState(2.0, vec3(0.0));
}

bool minip_sees(Style s, vec2 min_max)
{
  return interval_sees(s.range.xy, s.range.z, min_max);
}

bool minip_visible(Style s, float v)
{
  return interval_visible(s.range.xy, s.range.z, v);
}

/* Returns 1, so the first sample in range sets the depth. */
float minip_accumulate(inout Composite acc, Style s, float v, Sample x)
{
  float f = (v - s.range.x) * s.range.z;
  if (f < acc.minip.fmin) {
    acc.minip.fmin = f;
    acc.minip.min_c = f * s.color.rgb;
  }
  return 1.0;
}

bool minip_stops_on_opacity(Style s)
{
  return true;
}

void minip_finish(inout Composite acc)
{
  if (acc.minip.fmin <= 1.0) {
    acc.C += (1.0 - acc.A) * acc.minip.min_c;
    acc.A = 1.0;
  }
}
