/* Cutters along the march's rays (WITH_CUTTERS; reference/cutters.py is the twin and says what each
 * does; cutter_shapes.glsl has the shapes and their tests at a point): frame.cutter_cap[i] = (0, the
 * grey window's low, 1 / its width, 0), frame.cutters = (count, 1 where the outside style has a ramp,
 * the same inside, 0).
 * A ray meets each shape in one interval [a, b) of t, in closed form. The HIDE cutters that keep one
 * interval (planes, inverted shapes) clip the ray's visible interval (visible_interval: every ray the
 * march or a tracing mode follows); with CUTTER_EVENTS the others' holes and the INSIDE cutters' ends
 * are events of the march, between which the region and the kept part stay as they are. With
 * CUTTER_CAPS (some cutter caps) the camera ray ends on the first cap that shows, found before the
 * march (cut_ray_begin) and drawn after it, so that the march's loop holds no cap code. Each is
 * compiled in only where needed: llvmpipe pays for the code. */

#ifdef WITH_CUTTERS
#define CUT_OPEN (0.5 * NO_HIT)     /* an interval end beyond this is open */

/* The t interval where |o + t d| <= 1 along one axis. */
vec2 cut_slab(float o, float d)
{
  if (d == 0.0) {
    return abs(o) <= 1.0 ? vec2(-NO_HIT, NO_HIT) : vec2(NO_HIT, -NO_HIT);
  }
  float ta = (-1.0 - o) / d;
  float tb = (1.0 - o) / d;
  return vec2(min(ta, tb), max(ta, tb));
}

/* The t interval where qa t^2 + 2 qb t + qc <= 0 (qa >= 0). */
vec2 cut_quadratic(float qa, float qb, float qc)
{
  if (qa == 0.0) {
    return qc <= 0.0 ? vec2(-NO_HIT, NO_HIT) : vec2(NO_HIT, -NO_HIT);
  }
  float disc = qb * qb - qa * qc;
  if (disc < 0.0) {
    return vec2(NO_HIT, -NO_HIT);
  }
  float root = sqrt(disc);
  return vec2((-qb - root) / qa, (-qb + root) / qa);
}

/* The ray's t interval in cutter i's shape (before invert): x > y where it misses, +-NO_HIT open. */
vec2 cutter_span(int i, vec3 origin, vec3 dir)
{
  mat4 m = frame.cutter_matrix[i];
  vec3 o = (m * vec4(origin, 1.0)).xyz;
  vec3 d = (m * vec4(dir, 0.0)).xyz;
  int shape = int(frame.cutter_params[i].x);
  if (shape == CUTTER_PLANE) {          /* z < 0 */
    if (d.z == 0.0) {
      return o.z < 0.0 ? vec2(-NO_HIT, NO_HIT) : vec2(NO_HIT, -NO_HIT);
    }
    float t0 = -o.z / d.z;
    return d.z > 0.0 ? vec2(-NO_HIT, t0) : vec2(t0, NO_HIT);
  }
  if (shape == CUTTER_SPHERE) {
    return cut_quadratic(dot(d, d), dot(o, d), dot(o, o) - 1.0);
  }
  vec2 z = cut_slab(o.z, d.z);
  if (shape == CUTTER_CYLINDER) {
    vec2 r = cut_quadratic(dot(d.xy, d.xy), dot(o.xy, d.xy), dot(o.xy, o.xy) - 1.0);
    return vec2(max(r.x, z.x), min(r.y, z.y));
  }
  vec2 x = cut_slab(o.x, d.x);
  vec2 y = cut_slab(o.y, d.y);
  return vec2(max(max(x.x, y.x), z.x), min(min(x.y, y.y), z.y));
}

/* The interval every HIDE cutter that keeps one interval keeps of the ray (x > y: none), and in z the
 * cutter where it starts (-1: none). */
vec3 cut_interval_of(vec3 origin, vec3 dir)
{
  vec3 kept = vec3(-NO_HIT, NO_HIT, -1.0);
  int count = cutter_count();
  for (int i = 0; i < count; i++) {
    if (cutter_operation(i) != CUT_HIDE || cutter_makes_holes(i)) {
      continue;
    }
    vec2 s = cutter_span(i, origin, dir);
    vec2 keep = s;                      /* inverted: its shape */
    if (!cutter_inverted(i)) {          /* what is not in it: a half-line, or all */
      keep = s.x > s.y ? vec2(-NO_HIT, NO_HIT) : (s.x <= -CUT_OPEN ? vec2(s.y, NO_HIT) : vec2(-NO_HIT, s.x));
    }
    if (keep.x > kept.x) {
      kept.x = keep.x;
      kept.z = float(i);
    }
    kept.y = min(kept.y, keep.y);
  }
  return kept;
}

vec2 cut_interval(Ray r)
{
  return cut_interval_of(r.origin, r.dir).xy;
}

/* Whether cutter i's cap is drawn with the region style's ramp: a ramp cap where that style has one. */
bool cap_ramp(int i, bool inside)
{
  return frame.cutter_params[i].w > 1.5 && (inside ? frame.cutters.z : frame.cutters.y) > 0.5;
}

/* Whether the cut face at t shows: greyscale over the cutter's window where the value is at or above
 * its low end, or the region style's colour ramp where the style sees the value; elsewhere (air below
 * the window) the cut stays open. inside, v: the point's region and value, for draw_cap_at. */
bool cap_shows(Ray r, float t, int i, out bool inside, out float v)
{
  vec3 p = r.o_i + t * r.d_i;
  inside = false;
  if (frame.cutters.y > 0.5 || frame.cutters.z > 0.5) {     /* only a ramp cap asks the region */
    inside = region_inside_at(p, r.origin + t * r.dir);
  }
  v = sample_volume(p);
  return cap_ramp(i, inside) ? region_visible(inside, region_style(inside), v) : v >= frame.cutter_cap[i].y;
}

/* The cap that shows at t, opaque, flat shaded with the cutter's normal. */
void draw_cap_at(inout Composite acc, Ray r, float t, int i, bool inside, float v)
{
  Style s = region_style(inside);
  vec4 cap = frame.cutter_cap[i];
  vec3 world = r.origin + t * r.dir;
  vec3 c = cap_ramp(i, inside) ? ramp_at(s, (v - s.range.x) * s.range.z).rgb
                               : vec3(clamp((v - cap.y) * cap.z, 0.0, 1.0));
  float shade = 0.25 + 0.75 * abs(dot(cutter_normal(i, world), r.dir));
  composite_sample(acc, c * shade, 1.0);
  if (acc.depth == FAR_DEPTH) {
    acc.depth = view_depth(r, t);
  }
}

/* The camera ray, worked out once where the march begins (cut_ray_begin): the part the cutters that
 * keep one interval keep (and the cutting slices, slices_cut: x, y) with in z the cutter where it
 * begins (-1: none or a slice), and with events its interval in each cutter's shape (the events and
 * the caps ask for them again and again; each is two matrix products from the block). */
vec3 ray_kept;
#ifdef CUTTER_EVENTS
vec2 ray_spans[MAX_CUTTERS];
#endif

/* Whether the camera ray's point at t is kept by every HIDE cutter and cutting slice (the envelope's
 * surface and a cap are drawn only there). */
bool ray_keeps(float t)
{
  bool keep = t >= ray_kept.x && t <= ray_kept.y;
#ifdef CUTTER_EVENTS
  int count = cutter_count();
  for (int i = 0; i < count; i++) {
    if (cutter_makes_holes(i)) {
      vec2 s = ray_spans[i];
      keep = keep && !(s.x <= t && t < s.y);
    }
  }
#endif
  return keep;
}

#ifdef CUTTER_CAPS
/* The cap the camera ray ends on: where, whose, and the point's region and value (cap_shows). */
struct EndCap {
  float t;           /* NO_HIT: none */
  int cutter;
  bool inside;
  float value;
};
EndCap ray_cap;

/* The first place at or after t (after t where strict) where the kept part of the camera ray begins
 * on a capping cutter's face, within the box and in front of the opaque meshes (the kept interval's
 * start, a hole's far end, where no other cutter hides it); NO_HIT: none. cutter: whose face it is. */
float cut_next_cap(Ray r, float t, bool strict, out int cutter)
{
  float t_last = min(ray_kept.y, r.t_exit);
  float best = NO_HIT;
  cutter = -1;
  int count = cutter_count();
  for (int i = 0; i < count; i++) {
    if (!cutter_caps(i)) {
      continue;
    }
    float c = int(ray_kept.z) == i ? ray_kept.x : NO_HIT;
#ifdef CUTTER_EVENTS
    if (cutter_makes_holes(i)) {
      vec2 s = ray_spans[i];
      c = s.x <= s.y ? s.y : NO_HIT;
    }
#endif
    bool ahead = strict ? c > t : c >= t;
    if (ahead && c >= r.t_enter && c <= t_last && c < best && ray_keeps(c)) {
      best = c;
      cutter = i;
    }
  }
  return best;
}

/* The first cap along the camera ray that shows. Whether one shows depends on its point alone, so
 * the march need not reach it to know: the march ends there and draws it after its loop. */
EndCap cut_end_cap(Ray r)
{
  EndCap cap = EndCap(NO_HIT, -1, false, 0.0);
  int cutter;
  float t = cut_next_cap(r, r.t_enter, false, cutter);
  /* a loop, which llvmpipe skips where none of the 8 rays it runs together meets a cap face */
  for (int n = 0; n < MAX_CUTTERS && is_hit(t); n++) {
    bool inside;
    float v;
    if (cap_shows(r, t, cutter, inside, v)) {
      cap = EndCap(t, cutter, inside, v);
      break;
    }
    t = cut_next_cap(r, t, true, cutter);
  }
  return cap;
}

/* The visible interval past the start of the kept part (with events, past the holes the ray starts
 * in): empty where the ray's cap lies there, in front of every sample. */
vec2 cut_before_cap(vec2 visible)
{
  return ray_cap.t <= visible.x ? vec2(visible.x, -NO_HIT) : visible;
}

/* Draw the cap the march ended on (ray_cap), where it reached it. */
void draw_end_cap(inout Composite acc, Ray r)
{
  RARELY(is_hit(ray_cap.t)) {
    draw_cap_at(acc, r, ray_cap.t, ray_cap.cutter, ray_cap.inside, ray_cap.value);
  }
}
#endif

/* The camera ray's visible interval within what the cutters keep (ray_kept, ray_spans), and with
 * caps its end: r.t_exit moves to the cap it ends on (ray_cap), so the march, its events and the
 * slices it meets stop there. */
vec2 cut_ray_begin(inout Ray r, vec2 sliced)
{
  ray_kept = cut_interval_of(r.origin, r.dir);
  /* sliced: what the cutting slices leave (slices_cut); a cap or surface beyond it is cut away */
  ray_kept = sliced.x > ray_kept.x ? vec3(sliced.x, ray_kept.y, -1.0) : ray_kept;
  ray_kept.y = min(ray_kept.y, sliced.y);
#ifdef CUTTER_EVENTS
  for (int i = 0; i < cutter_count(); i++) {
    ray_spans[i] = cutter_span(i, r.origin, r.dir);
  }
#endif
#ifdef CUTTER_CAPS
  ray_cap = cut_end_cap(r);
  r.t_exit = min(r.t_exit, ray_cap.t);
#endif
  return visible_interval_kept(r, ray_kept.xy);
}

#ifdef CUTTER_EVENTS
/* The cutters along one camera ray, between the march's events. */
struct Cuts {
  float t_end;       /* no hole or INSIDE cutter event after this (the visible interval's end) */
  float t_at;        /* those events are handled up to here */
  float t_next;      /* the next event: a hole's start or an INSIDE cutter's end; NO_HIT: none */
  int force;         /* the INSIDE cutters' say on the region until the next event */
};

/* Past the holes t lies in, one after another: where the kept part resumes. */
float cut_resume(float t)
{
  int count = cutter_count();
  for (int pass = 0; pass < count; pass++) {
    bool moved = false;
    for (int i = 0; i < count; i++) {
      if (cutter_makes_holes(i)) {
        vec2 s = ray_spans[i];
        if (s.x <= t && t < s.y) {
          t = s.y;
          moved = true;
        }
      }
    }
    if (!moved) {
      break;
    }
  }
  return t;
}

/* The INSIDE cutters' say on the region just after t on the ray. */
int cut_force(float t)
{
  int force = -1;
  int count = cutter_count();
  for (int i = 0; i < count; i++) {
    if (cutter_operation(i) != CUT_HIDE) {
      vec2 s = ray_spans[i];
      force = cut_fold(force, i, s.x <= t && t < s.y);
    }
  }
  return force;
}

/* The first end of an INSIDE cutter's interval or start of a hole after t, up to t_end; else NO_HIT. */
float cut_next(float t, float t_end)
{
  float next = NO_HIT;
  int count = cutter_count();
  for (int i = 0; i < count; i++) {
    bool inside_op = cutter_operation(i) != CUT_HIDE;
    if (inside_op || cutter_makes_holes(i)) {
      vec2 s = ray_spans[i];
      if (s.x <= s.y) {
        next = s.x > t ? min(next, s.x) : next;
        next = inside_op && s.y > t && s.y < CUT_OPEN ? min(next, s.y) : next;
      }
    }
  }
  return next <= t_end ? next : NO_HIT;
}

/* The cutters' events at the march's start (visible: cut_ray_begin's interval): its start moves past
 * the holes it lies in. */
void cuts_begin(out Cuts cut, inout vec2 visible)
{
  cut.t_end = visible.y;
  visible.x = cut_resume(visible.x);
  cut.t_at = visible.x;
  cut.force = cut_force(visible.x);
  cut.t_next = cut_next(visible.x, cut.t_end);
}

/* The march's cutter event at cut.t_next: a hole (k jumps past it) or an INSIDE cutter's end (the
 * region changes). */
void cut_event(inout Cuts cut, Ray r, inout int k, float jit, float step_len)
{
  float t = cut.t_next;
  float resume = cut_resume(t);
  if (resume > t) {
    k = max(k, int(ceil((resume - r.t_enter) / step_len - jit)));
  }
  cut.t_at = resume;
  cut.force = cut_force(resume);
  cut.t_next = cut_next(cut.t_at, cut.t_end);
}
#endif
#endif
