/* Isosurface: the first sample at or above the iso value, refined by BISECTION_STEPS bisection
 * steps towards the grid point before it, drawn in the base colour with the surface's opacity,
 * always shaded (Blinn-Phong) by the gradient there; the refinement and shading run once per ray,
 * in the finish. The numpy twin is reference/modes/iso.py; the
 * style is packed by modes/iso.py:
 *   range = (iso value, 0, 0, 0)
 *   color = (base colour, surface opacity)
 *   params = (0, 0, 0, scene lights); shading = (ambient, diffuse, specular, shininess) */

bool iso_sees(Style s, vec2 min_max)
{
  return min_max.y >= s.range.x;
}

bool iso_visible(Style s, float v)
{
  return v >= s.range.x;
}

/* The hit's opacity counts at once (what lies behind is seen through it); its refinement and shading
 * wait for the finish, once per ray: llvmpipe would run them, masked, at every sample of the loop.
 * The colour is linear in C, so adding (1 - A) a c at the end is the same sum. */
float iso_accumulate(inout Composite acc, Style s, float v, Sample x)
{
  if (acc.iso_hit) {
    return 0.0;
  }
  acc.iso_hit = true;
  float a = s.color.a;
  acc.deferred_w = (1.0 - acc.A) * a;
  acc.iso_p = x.p;
  acc.iso_dp = x.dp;
  acc.iso_t = x.t;
  acc.iso_row = s.lut_row;
  acc.iso_first = acc.depth == FAR_DEPTH && a > 0.0;
  acc.iso_origin = x.origin;
  acc.iso_dir = x.dir;
  acc.A += (1.0 - acc.A) * a;
  return a;
}

bool iso_stops_on_opacity(Style s)
{
  return true;
}

/* The hit refined by bisection towards the grid point before it, shaded there, added to C; it sets
 * the depth where it was the first visible sample. Runs first among the finishes (region_dispatch),
 * as if it had been added at the hit. */
void iso_finish(inout Composite acc)
{
  if (!acc.iso_hit) {
    return;
  }
  Style s = region_style(acc.iso_row == 1);
  float back = -1.0;             /* the hit lies in (back, ahead] steps from the sample */
  float ahead = 0.0;
  for (int i = 0; i < BISECTION_STEPS; i++) {
    float mid = 0.5 * (back + ahead);
    if (sample_volume(acc.iso_p + mid * acc.iso_dp) >= s.range.x) {
      ahead = mid;
    }
    else {
      back = mid;
    }
  }
  float hit = 0.5 * (back + ahead);
  float t = acc.iso_t + hit * frame.march.x;     /* Sample.step is the march's step */
  vec3 c = blinn_phong(s.color.rgb, world_normal(index_gradient(acc.iso_p + hit * acc.iso_dp)),
                       acc.iso_origin + t * acc.iso_dir, acc.iso_dir, s.shading, s.params.w > 0.5);
  acc.C += acc.deferred_w * c;
  if (acc.iso_first) {
    acc.depth = -dot(frame.view_z_row, vec4(acc.iso_origin + t * acc.iso_dir, 1.0));
  }
}
