/* Isosurface: the first sample at or above the iso value, refined by BISECTION_STEPS bisection
 * steps towards the grid point before it, drawn in the base colour with the surface's opacity,
 * always shaded (Blinn-Phong) by the gradient there; the refinement and shading run once per ray,
 * in the finish. The numpy twin is reference/modes/iso.py; the
 * style is packed by modes/iso.py:
 *   range = (iso value, 0, 0, 0)
 *   color = (base colour, surface opacity)
 *   lighting, shading: its shading capability's (always shaded; lighting.z: scene lights) */

/* The isosurface's per-ray state, acc.iso: the hit, kept for the finish. It defers the hit's colour
 * (Mode.defers_colour): deferred_w is its weight in C, which whatever scales C scales too. */
struct IsoState {
  bool hit;                      /* the ray has hit it, at the sample below */
  float deferred_w;              /* (1 - A) a at the hit */
  vec3 p;                        /* the hit sample: index position, step, ray parameter, */
  vec3 dp;
  float t;
  int row;                       /* its region (Style.lut_row), */
  bool first;                    /* whether it set the depth, */
  vec3 origin;                   /* and the ray (world) */
  vec3 dir;
};

IsoState iso_init()
{
  return IsoState(false, 0.0, vec3(0.0), vec3(0.0), 0.0, 0, false, vec3(0.0), vec3(0.0));
}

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
  if (acc.iso.hit) {
    return 0.0;
  }
  acc.iso.hit = true;
  float a = s.color.a;
  acc.iso.deferred_w = (1.0 - acc.A) * a;
  acc.iso.p = x.p;
  acc.iso.dp = x.dp;
  acc.iso.t = x.t;
  acc.iso.row = s.lut_row;
  acc.iso.first = acc.depth == FAR_DEPTH && a > 0.0;
  acc.iso.origin = x.origin;
  acc.iso.dir = x.dir;
  acc.A += (1.0 - acc.A) * a;
  return a;
}

bool iso_stops_on_opacity(Style s)
{
  return true;
}

/* The hit refined by bisection towards the grid point before it, shaded there, added to C; it sets
 * the depth where it was the first visible sample. Runs first among the finishes (it defers a colour:
 * modes.finish_order), as if it had been added at the hit. */
void iso_finish(inout Composite acc)
{
  if (!acc.iso.hit) {
    return;
  }
  Style s = region_style(acc.iso.row == 1);
  float back = -1.0;             /* the hit lies in (back, ahead] steps from the sample */
  float ahead = 0.0;
  for (int i = 0; i < BISECTION_STEPS; i++) {
    float mid = 0.5 * (back + ahead);
    if (sample_volume(acc.iso.p + mid * acc.iso.dp) >= s.range.x) {
      ahead = mid;
    }
    else {
      back = mid;
    }
  }
  float hit = 0.5 * (back + ahead);
  float t = acc.iso.t + hit * frame.march.x;     /* Sample.step is the march's step */
  vec3 c = light_sample(s, s.color.rgb, world_normal(index_gradient(acc.iso.p + hit * acc.iso.dp)),
                        acc.iso.origin + t * acc.iso.dir, acc.iso.dir);
  acc.C += acc.iso.deferred_w * c;
  if (acc.iso.first) {
    acc.depth = -dot(frame.view_z_row, vec4(acc.iso.origin + t * acc.iso.dir, 1.0));
  }
}
