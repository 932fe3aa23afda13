/* MIDA (Bruckner and Groeller 2009; DESIGN.md "MIDA"): gamma -1 is direct volume rendering, 0 MIDA,
 * +1 maximum intensity projection. The numpy twin is reference/modes/mida.py; the style is packed
 * by modes/mida.py:
 *   range = (low, high, 1 / (high - low) or 0 when the range is empty, gamma)
 *   color = (compensated base colour, opacity at the top of the range); with a colour ramp the
 *           base colour is the compensation gain, which multiplies the ramp's colour at f
 *   params = (1 with a colour ramp, else 0; 0, 0, 0)
 *   lighting, shading: its shading capability's (march_common.glsl Style, shade_sample)
 *   gains = (the MIP colour's gain over the accumulated colour's: no compensation at the MIP end, 0, 0, 0)
 * Shading changes the sample's colour c (and the gradient its opacity a); the accumulation is MIDA's. */

/* MIDA's per-ray state, acc.mida (one for both regions where both are MIDA): the running maximum
 * carries across regions, as the colour does. */
struct MidaState {
  float fmax;                    /* running maximum of the normalised value */
  vec3 mip_c;                    /* colour of the sample that set it */
  float mip_gamma;               /* and its region's MIP share (gamma > 0) */
};

MidaState mida_init()
{
  return MidaState(0.0, vec3(0.0), 0.0);
}

/* Classify a macro cell: can a value in [min_max.x, min_max.y] be visible? */
bool mida_sees(Style s, vec2 min_max)
{
  return interval_sees(s.range.xy, s.range.z, min_max);
}

/* Classify a sample value. */
bool mida_visible(Style s, float v)
{
  return interval_visible(s.range.xy, s.range.z, v);
}

/* Accumulate a visible sample; returns its opacity. x.exponent: step / voxel edge. */
float mida_accumulate(inout Composite acc, Style s, float v, Sample x)
{
  float exponent = x.exponent;
  float f = (v - s.range.x) * s.range.z;
  vec3 c = f * s.color.rgb;
#ifdef WITH_RAMP                 /* some MIDA style of the pass colours by its ramp */
  if (s.params.x > 0.5) {        /* a style's choice: the same for every sample of the pass */
    c *= ramp_at(s, f).rgb;
  }
#endif
  float alpha_factor = 1.0;
  c = shade_sample(s, x, c, alpha_factor);
#ifdef OPACITY_EXPONENT          /* samples per voxel other than 1: the step-size correction */
  float a = 1.0 - pow(max(1.0 - s.color.a * f * alpha_factor, 0.0), exponent);
#else                            /* the exponent is 1 (llvmpipe's pow was a sixth of the frame) */
  float a = 1.0 - max(1.0 - s.color.a * f * alpha_factor, 0.0);
#endif
  float delta = f > acc.mida.fmax ? f - acc.mida.fmax : 0.0;
  float beta = 1.0 - delta * (1.0 + min(s.range.w, 0.0));
  acc.C = beta * acc.C + (1.0 - beta * acc.A) * a * c;
  composite_scale_deferred(acc, beta);     /* a colour still to be added to C is part of C */
  acc.A = beta * acc.A + (1.0 - beta * acc.A) * a;
  if (f > acc.mida.fmax) {
    acc.mida.fmax = f;
    acc.mida.mip_c = c * s.gains.x;
    acc.mida.mip_gamma = max(s.range.w, 0.0);
  }
  return a;
}

/* Only pure DVR (gamma -1, beta always 1) may stop on opacity alone; otherwise a later, higher
 * sample can still lower beta until the running maximum reaches the top of the range. */
bool mida_stops_on_opacity(Style s)
{
  return s.range.w <= -1.0;
}

/* Once the running maximum is at the top of the range, no later sample lowers beta: the ray may
 * stop on opacity whatever the gamma (region_dispatch's regions_settled). */
bool mida_settled(Composite acc)
{
  return acc.mida.fmax >= 1.0;
}

/* After the march: blend the MIP of the ray once, with the gamma of the region that set the maximum. */
void mida_finish(inout Composite acc)
{
  acc.C = mix(acc.C, acc.mida.mip_c, acc.mida.mip_gamma);
  acc.A = mix(acc.A, acc.mida.fmax, acc.mida.mip_gamma);
}
