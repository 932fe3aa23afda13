/* The envelopes: the 2D screen envelope (strokes in the camera frame) and, with WITH_ENVELOPE, the
 * 3D one (the baked metaball field, brush preview included). Samples inside use the inside style.
 * With WITH_SURFACE the 3D envelope's surface is drawn, and the ray is cut into segments at its
 * crossings: searched on the field's own grid (points one field texel apart, skipping macro cells
 * whose field lies wholly on one side), each refined by BISECTION_STEPS bisection steps;
 * reference/mida.py envelope_crossings is the spec. Without the surface, samples in straddling
 * cells look the field up one by one (PER_SAMPLE_REGIONS). */

#if defined(WITH_ENVELOPE) && !defined(WITH_SURFACE)
/* Without the surface, each sample in a macro cell that straddles the threshold is classified by
 * its own field lookup (cheaper than searching the crossings: only samples that are drawn pay). */
#define PER_SAMPLE_REGIONS
#endif

float screen_field(vec2 uv)
{
  float value = 0.0;
  int count = int(frame.screen.x);
  for (int i = 0; i < count; i++) {
    vec4 s = frame.strokes[i];
    vec2 d2 = (uv - s.xy) * vec2(frame.screen.z, 1.0);
    float d = 1.0 - dot(d2, d2) / (s.z * s.z);
    value += d > 0.0 ? s.w * d * d * d : 0.0;
  }
  return value;
}

struct ScreenEnvelope {
  float value;                   /* screen field minus threshold: positive inside */
  bool inside;
  float edge;                    /* its screen-space derivative, for the outline */
};

/* Call in uniform control flow: the outline needs the derivative. */
ScreenEnvelope screen_envelope(Ray r)
{
  ScreenEnvelope s = ScreenEnvelope(0.0, false, 0.0);
#ifdef WITH_SCREEN    /* compiled in only with strokes: llvmpipe runs an if-body even where its test fails */
  if (frame.screen.x > 0.0) {
    vec4 cam = frame.world_to_camera * vec4(r.origin + r.dir, 1.0);
    vec2 uv = cam.xy / cam.w * 0.5 + 0.5;
    s.value = screen_field(uv) - frame.screen.y;
    s.inside = s.value > 0.0;
  }
  s.edge = fwidth(s.value);
#endif
  return s;
}

/* The 2D envelope drawn over the frame, once, on the nearest volume's pass. */
vec4 screen_overlay(vec4 result, ScreenEnvelope s)
{
#ifdef WITH_SCREEN
  if (frame.screen.w > 0.5 && frame.screen.x > 0.0) {
    bool draw = frame.screen_flags.x > 0.5 ? abs(s.value) < s.edge : s.inside;
    if (draw) {
      float alpha = frame.screen_color.a;
      result = vec4(frame.screen_color.rgb * alpha, alpha) + (1.0 - alpha) * result;
    }
  }
#endif
  return result;
}

#ifdef WITH_ENVELOPE
float field_at(vec3 p)
{
  vec3 f = frame.envelope.xyz;
  vec3 uvw = clamp((p + 0.5) / frame.dims.xyz, 0.5 / f, 1.0 - 0.5 / f);
  return texture(field_tex, uvw.zyx).r;
}

/* The 3D envelope along one ray. */
struct Envelope {
  float threshold;
  bool has_field;                /* the field applies (the 2D envelope does not already hold the ray) */
#ifdef WITH_SURFACE
  float surface_alpha;
  float h;                       /* search step (world units) */
  float t_end;                   /* crossings are searched up to here */
  int m;                         /* the search point reached, at t_enter + m h */
  bool g;                        /* its side */
#endif
};
#endif

#if defined(PER_SAMPLE_REGIONS) || defined(WITH_LABELS)
/* Can either region's style see a value of the cell, in the region(s) the cell holds? */
bool cell_sees(int region, vec2 values)
{
  bool sees_out = region_sees(false, region_style(false), values);
  bool sees_in = region_sees(true, region_style(true), values);
  return !(region == OUTSIDE ? !sees_out : region == INSIDE ? !sees_in : (!sees_out && !sees_in));
}
#endif

#ifdef PER_SAMPLE_REGIONS
/* OUTSIDE, INSIDE, or STRADDLE where the cell's field spans the threshold. */
int cell_region(Envelope env, ivec3 cell, bool in_screen_envelope)
{
  if (env.has_field) {
    vec2 field_range = texelFetch(field_cells_tex, cell.zyx, 0).rg;
    return field_range.x > env.threshold ? INSIDE : (field_range.y <= env.threshold ? OUTSIDE : STRADDLE);
  }
  return in_screen_envelope ? INSIDE : OUTSIDE;
}

bool sample_inside(Envelope env, int region, vec3 p)
{
  return region == INSIDE || (region == STRADDLE && field_at(p) > env.threshold);
}
#endif

#ifdef WITH_SURFACE
/* Field gradient at a surface point p (where the field is the threshold): forward differences
 * over one field texel, three lookups. */
vec3 field_gradient(vec3 p, float threshold)
{
  vec3 h = frame.dims.xyz / frame.envelope.xyz; /* one field texel, in voxels */
  return (vec3(field_at(p + vec3(h.x, 0, 0)), field_at(p + vec3(0, h.y, 0)), field_at(p + vec3(0, 0, h.z)))
          - threshold) / h;
}

/* The next envelope crossing after search point env.m (on side env.g) with t <= env.t_end, or
 * NO_HIT. Points are tested one by one where their macro cell's field straddles the threshold; a
 * cell wholly on one side gives all its points that side without a lookup. */
float next_crossing(inout Envelope env, Ray r)
{
  float t0 = r.t_enter;
  float h = env.h;
  float threshold = env.threshold;
  int m = env.m;
  bool g = env.g;
  int m_end = int(floor((env.t_end - t0) / h)) + 1;  /* the first point past t_end */
  int limit = int(frame.field_march.y);
  bool found = false;
  /* the search loop tests one point per iteration and nothing else (llvmpipe pays for all of a
   * loop's body at every iteration); the bisection runs once, after it */
  for (int it = 0; it < limit && m < m_end && !found; it++) {
    vec3 pb = r.o_i + (t0 + float(m + 1) * h) * r.d_i;
    ivec3 cell = cell_of(pb);
    vec2 range = texelFetch(field_cells_tex, cell.zyx, 0).rg;
    bool uniform_side = range.x > threshold || range.y <= threshold;
    bool gb = uniform_side ? range.x > threshold : field_at(pb) > threshold;
    found = gb != g;
    /* no crossing before point m + 1; in a one-sided cell, none before its last point either */
    int last = m + 1;
    if (uniform_side && !found) {
      float t_leave = cell_exit(cell, r);
      last = max(last, min(int(ceil((t_leave - t0) / h - 1.0e-4)) - 1, m_end));
    }
    m = found ? m : last;
  }
  env.m = m;
  if (!found) {
    return NO_HIT;
  }
  /* the crossing lies between points m and m + 1 */
  float ta = t0 + float(m) * h;
  float tc = t0 + float(m + 1) * h;
  for (int b = 0; b < BISECTION_STEPS; b++) {
    float tm = 0.5 * (ta + tc);
    if ((field_at(r.o_i + tm * r.d_i) > threshold) == g) {
      ta = tm;
    }
    else {
      tc = tm;
    }
  }
  env.m = m + 1;
  env.g = !g;
  float ts = 0.5 * (ta + tc);
  return ts <= env.t_end ? ts : NO_HIT;
}
#endif

#ifdef WITH_ENVELOPE
/* The envelope on this ray: sets which region the ray starts in; returns the first crossing. */
float envelope_begin(out Envelope env, Ray r, bool in_screen_envelope, vec2 visible, inout bool inside)
{
  env.threshold = frame.envelope.w;
  env.has_field = env.threshold > 0.0 && !in_screen_envelope;
#ifdef WITH_SURFACE
  env.surface_alpha = env.has_field ? frame.envelope_color.a : 0.0;
  env.h = frame.field_march.x;
  /* with the surface drawn, crossings count from the box entry; without it, only where samples are */
  env.t_end = env.surface_alpha > 0.0 ? r.t_exit : visible.y;
  env.m = 0;
  env.g = false;
  if (env.has_field) {
    env.m = env.surface_alpha > 0.0 ? 0 : max(0, int(floor((visible.x - r.t_enter) / env.h)));
    env.g = field_at(r.o_i + (r.t_enter + float(env.m) * env.h) * r.d_i) > env.threshold;
    inside = env.g;
    return next_crossing(env, r);
  }
#endif
  return NO_HIT;
}
#endif

#ifdef WITH_SURFACE
/* The envelope surface at t, shaded with the field gradient as its normal. */
void draw_surface(inout Composite acc, Envelope env, Ray r, float t)
{
  vec3 normal = normalize(transpose(mat3(frame.world_to_index)) * field_gradient(r.o_i + t * r.d_i, env.threshold));
  float shade = 0.25 + 0.75 * abs(dot(normal, r.dir));
  vec3 c_s = frame.envelope_color.rgb * shade;
  composite_sample(acc, c_s, env.surface_alpha);
  if (acc.depth == FAR_DEPTH) {
    acc.depth = view_depth(r, t);
  }
}
#endif
