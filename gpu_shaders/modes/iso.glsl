/* Isosurface: the first sample at or above the iso value, refined by BISECTION_STEPS bisection
 * steps towards the grid point before it, drawn in the base colour with the surface's opacity,
 * always shaded (Blinn-Phong) by the gradient there. The numpy twin is reference/modes/iso.py; the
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

float iso_accumulate(inout Composite acc, Style s, float v, Sample x)
{
  if (acc.iso_hit) {
    return 0.0;
  }
  acc.iso_hit = true;
  float back = -1.0;             /* the hit lies in (back, ahead] steps from this sample */
  float ahead = 0.0;
  for (int i = 0; i < BISECTION_STEPS; i++) {
    float mid = 0.5 * (back + ahead);
    if (sample_volume(x.p + mid * x.dp) >= s.range.x) {
      ahead = mid;
    }
    else {
      back = mid;
    }
  }
  float hit = 0.5 * (back + ahead);
  float a = s.color.a;
  vec3 c = blinn_phong(s.color.rgb, world_normal(index_gradient(x.p + hit * x.dp)),
                       x.origin + (x.t + hit * x.step) * x.dir, x.dir, s.shading, s.params.w > 0.5);
  acc.C += (1.0 - acc.A) * a * c;
  acc.A += (1.0 - acc.A) * a;
  if (acc.depth == FAR_DEPTH && a > 0.0) {
    acc.depth = sample_depth(x, x.t + hit * x.step);
  }
  return a;
}

bool iso_stops_on_opacity(Style s)
{
  return true;
}

void iso_finish(inout Composite acc)
{
}
