/* Cinematic: Monte Carlo volumetric path tracing of the medium its regions hold (in the spirit of
 * Kroes et al. 2012, Exposure Render). It takes over the whole ray (Mode.traces_ray): its trace runs
 * once per ray before the march, and the march leaves its regions' samples alone.
 * The medium: extinction density x ramp opacity per world unit, single-scattering albedo the ramp's
 * colour, Henyey-Greenstein phase of anisotropy g, in the style of the region each point lies in
 * (region_inside_at); a region of another mode holds no medium. Distances are drawn by delta tracking
 * (the camera ray, each bounce) and shadow rays weighed by ratio tracking, both against the majorant of
 * each macro cell (cells_tex's [min, max] through the style's majorant table), so that empty cells cost
 * one step and dense ones do not shorten the steps elsewhere. At each collision: next-event estimation
 * to the scene's lights (sun, point, spot; frame.light_*) and to the World (a uniform environment of
 * radiance frame.world, one phase-sampled direction), then a phase-sampled bounce, up to the style's
 * maximum. A camera ray whose path collides hides what lies behind the collision (its radiance is
 * composited there, opacity 1, in the finish); one that passes through lets it show, so the mean over
 * samples is the medium's scattered light plus its transmittance times what lies behind.
 * Random numbers: a PCG stream per pixel, frame and sample (frame.march.w, frame.sampling.x), so that a
 * frame is the same whoever renders it. The numpy twin is reference/modes/cinematic.py; the style is
 * packed by modes/cinematic.py:
 *   range = (low, high, 1 / (high - low) or 0 when it draws nothing, density)
 *   color = (lowest and highest value where the ramp's opacity may be > 0 (hull), anisotropy g,
 *            maximum scattering events of a path)
 *   frame.<region>_majorant: density x the ramp's largest opacity over each MAJORANT_BINS-th of the range */

#define CINEMATIC_PI 3.14159265358979

/* The path tracer's per-ray state, acc.cinematic: the camera path's collision and what it brought back. */
struct CinematicState {
  bool hit;                      /* the camera ray collided in the medium (this sample) */
  vec3 L;                        /* the radiance its path brought back from there */
  float depth;                   /* the view depth of that collision */
};

CinematicState cinematic_init()
{
  return CinematicState(false, vec3(0.0), FAR_DEPTH);
}

bool cinematic_sees(Style s, vec2 min_max)
{
  return interval_sees(s.color.xy, s.range.z, min_max);
}

bool cinematic_visible(Style s, float v)
{
  return interval_visible(s.color.xy, s.range.z, v);
}

/* The albedo of a collision at value v: the ramp's colour (the Denoising Albedo pass, denoise.glsl). */
vec3 cinematic_albedo(Style s, float v)
{
  return cinematic_visible(s, v) ? ramp_at(s, (v - s.range.x) * s.range.z).rgb : vec3(0.0);
}

/* The march never calls it: a tracing mode's samples are its trace's (gpu_shaders.TRACED_MARCH). */
float cinematic_accumulate(inout Composite acc, Style s, float v, Sample x)
{
  return 0.0;
}

bool cinematic_stops_on_opacity(Style s)
{
  return true;
}

/* The next number in [0, 1) of a PCG stream (an LCG step, then the PCG output permutation). */
float cinematic_random(inout uint state)
{
  state = state * 747796405u + 2891336453u;
  uint word = ((state >> ((state >> 28u) + 4u)) ^ state) * 277803737u;
  return float(((word >> 22u) ^ word) >> 8u) / 16777216.0;
}

/* The stream of a pixel, frame and sample: seeded as pixel_jitter is, apart from the march's jitter. */
uint cinematic_seed(vec2 full_px)
{
  uint seed = uint(frame.march.w) ^ (uint(frame.sampling.x) * 2654435769u);
  return pcg_hash(uint(full_px.x) + pcg_hash(uint(full_px.y) + pcg_hash(seed ^ 1540483477u)));
}

/* Henyey-Greenstein: the phase function (per steradian) at the cosine between the directions the
 * light travels before and after, and a direction drawn from it. */
float cinematic_phase(float cos_theta, float g)
{
  float d = 1.0 + g * g - 2.0 * g * cos_theta;
  return (1.0 - g * g) / (4.0 * CINEMATIC_PI * d * sqrt(d));
}

vec3 cinematic_scatter(vec3 dir, float g, inout uint rng)
{
  float u = cinematic_random(rng);
  float cos_t = 1.0 - 2.0 * u;
  if (abs(g) >= 1.0e-3) {
    float q = (1.0 - g * g) / (1.0 - g + 2.0 * g * u);
    cos_t = (1.0 + g * g - q * q) / (2.0 * g);
  }
  cos_t = clamp(cos_t, -1.0, 1.0);
  float sin_t = sqrt(max(0.0, 1.0 - cos_t * cos_t));
  float phi = 2.0 * CINEMATIC_PI * cinematic_random(rng);
  vec3 b1 = normalize(cross(dir, abs(dir.x) > 0.9 ? vec3(0.0, 1.0, 0.0) : vec3(1.0, 0.0, 0.0)));
  vec3 b2 = cross(dir, b1);
  return normalize(cos_t * dir + sin_t * (cos(phi) * b1 + sin(phi) * b2));
}

/* A style's majorant over a macro cell's [min, max]: the largest of its table over the parts of the
 * range the cell's values meet (0 where it sees none). */
float cinematic_style_majorant(Style s, vec2 values)
{
  if (!cinematic_sees(s, values)) {
    return 0.0;
  }
  float bins = float(MAJORANT_BINS);
  int first = clamp(int(floor((max(values.x, s.range.x) - s.range.x) * s.range.z * bins)), 0, MAJORANT_BINS - 1);
  int last = clamp(int(floor((min(values.y, s.range.y) - s.range.x) * s.range.z * bins)), 0, MAJORANT_BINS - 1);
  float mu = 0.0;
  for (int b = first; b <= last; b++) {
    vec4 row = s.lut_row == 1 ? frame.inside_majorant[b / 4] : frame.outside_majorant[b / 4];
    mu = max(mu, row[b % 4]);
  }
  return mu;
}

/* A macro cell's majorant: the largest of the traced regions' styles' (either region may hold a point
 * of the cell). */
float cinematic_majorant(vec2 values)
{
  float mu = region_traced(false) ? cinematic_style_majorant(region_style(false), values) : 0.0;
  return region_traced(true) ? max(mu, cinematic_style_majorant(region_style(true), values)) : mu;
}

/* The medium at a point: its extinction (per world unit), albedo, phase anisotropy and bounce limit,
 * in the style of the region the point lies in (nothing in a region of another mode). */
struct CinematicMedium {
  float sigma;
  vec3 albedo;
  float g;
  int bounces;
};

CinematicMedium cinematic_medium(vec3 p, vec3 world)
{
  CinematicMedium m = CinematicMedium(0.0, vec3(0.0), 0.0, 0);
  bool inside = region_inside_at(p, world);
  if (!region_traced(inside)) {
    return m;
  }
  Style s = region_style(inside);
  float v = sample_volume(p);
  if (cinematic_visible(s, v)) {
    vec4 rgba = ramp_at(s, (v - s.range.x) * s.range.z);
    m = CinematicMedium(s.range.w * rgba.a, rgba.rgb, s.color.z, int(s.color.w));
  }
  return m;
}

/* Walk r from t towards t_end cell by cell, drawing tentative collisions at each cell's majorant
 * (empty cells, and the empty block around them, are crossed in one step). Delta tracking (shadow
 * false): stops at the first real collision (true; t and m there). Ratio tracking (shadow true):
 * multiplies T by each tentative collision's null probability (Russian roulette below 0.1). */
bool cinematic_track(Ray r, inout float t, float t_end, bool shadow, inout float T, out CinematicMedium m,
                     inout uint rng)
{
  int limit = 4 * int(frame.dims.w) + 64;
  float nudge = 1.0e-4 * frame.march.x;     /* into the cell ahead, at a cell boundary */
  for (int i = 0; i < limit && t < t_end; i++) {
    ivec3 cell = cell_of(r.o_i + (t + nudge) * r.d_i);
    vec2 values = texelFetch(cells_tex, cell.zyx, 0).rg;
    float mu = cinematic_majorant(values);
    float t_cell = min(block_exit(cell, mu > 0.0 ? 0 : cell_reach_of(values), r), t_end);
    float t_next = mu > 0.0 ? t - log(1.0 - cinematic_random(rng)) / mu : NO_HIT;
    if (t_next >= t_cell) {
      t = max(t_cell, t + nudge);
      continue;
    }
    t = t_next;
    m = cinematic_medium(r.o_i + t * r.d_i, r.origin + t * r.dir);
    if (shadow) {
      T *= max(1.0 - m.sigma / mu, 0.0);
      if (T < 0.1) {
        if (cinematic_random(rng) >= T * 10.0) {
          T = 0.0;
          return false;
        }
        T = 0.1;
      }
    }
    else if (cinematic_random(rng) * mu < m.sigma) {
      return true;
    }
  }
  return false;
}

/* A ray from a world point, within the box of the cells some style sees (t from the point). */
Ray cinematic_ray(vec3 world, vec3 dir)
{
  Ray r;
  r.ndc = vec2(0.0);
  r.origin = world;
  r.dir = dir;
  r.o_i = (frame.world_to_index * vec4(world, 1.0)).xyz;
  r.d_i = (frame.world_to_index * vec4(dir, 0.0)).xyz;
  r.inv_d = 1.0 / r.d_i;
  r.t_enter = 0.0;
  r.t_exit = NO_HIT;
  return r;
}

/* The medium's transmittance from a world point along dir, up to distance (ratio tracking). */
float cinematic_transmittance(vec3 world, vec3 dir, float distance, inout uint rng)
{
  Ray r = cinematic_ray(world, dir);
  vec2 span = visible_interval(r);
  float t = span.x;
  float T = 1.0;
  CinematicMedium m;
  cinematic_track(r, t, min(span.y, distance), true, T, m, rng);
  return T;
}

/* Next-event estimation at a collision: the scene's lights (irradiance x phase x transmittance) and
 * the World (one direction drawn from the phase function: its weight, phase / pdf, is 1). */
vec3 cinematic_direct(vec3 world, vec3 dir, float g, inout uint rng)
{
  vec3 L = vec3(0.0);
  int count = int(frame.lights.x);
  for (int i = 0; i < count; i++) {
    vec4 lp = frame.light_pos[i];
    vec4 lc = frame.light_color[i];
    vec3 l = lp.xyz;
    vec3 e = lc.rgb;
    float distance = NO_HIT;
    if (lp.w > 0.5) {
      vec3 to_light = lp.xyz - world;
      float d2 = max(dot(to_light, to_light), 1.0e-12);
      distance = sqrt(d2);
      l = to_light / distance;
      e /= d2;
      if (lp.w > 1.5) {
        vec4 ld = frame.light_dir[i];
        e *= smoothstep(0.0, 1.0, (dot(-l, ld.xyz) - lc.w) / ld.w);
      }
    }
    if (max(e.r, max(e.g, e.b)) > 0.0) {
      L += e * cinematic_phase(dot(dir, l), g) * cinematic_transmittance(world, l, distance, rng);
    }
  }
  if (max(frame.world.r, max(frame.world.g, frame.world.b)) > 0.0) {
    vec3 w = cinematic_scatter(dir, g, rng);
    L += frame.world.rgb * cinematic_transmittance(world, w, NO_HIT, rng);
  }
  return L;
}

/* One path sample of the camera ray: where it first collides (NO_HIT: it passes through), and the
 * radiance scattered towards the camera there, kept for the finish. */
float cinematic_trace(inout Composite acc, Ray ray, vec2 full_px)
{
  uint rng = cinematic_seed(full_px);
  vec2 span = visible_interval(ray);
  float t = span.x;
  float T = 1.0;
  CinematicMedium m;
  if (!(span.x < span.y) || !cinematic_track(ray, t, span.y, false, T, m, rng)) {
    return NO_HIT;
  }
  acc.cinematic.hit = true;
  acc.cinematic.depth = view_depth(ray, t);
  float t_hit = t;
  vec3 world = ray.origin + t * ray.dir;
  vec3 dir = ray.dir;
  vec3 beta = vec3(1.0);
  vec3 L = vec3(0.0);
  for (int bounce = 1; bounce <= m.bounces; bounce++) {
    beta *= m.albedo;
    if (max(beta.r, max(beta.g, beta.b)) <= 0.0) {
      break;
    }
    L += beta * cinematic_direct(world, dir, m.g, rng);
    if (bounce == m.bounces) {
      break;
    }
    dir = cinematic_scatter(dir, m.g, rng);
    Ray r = cinematic_ray(world, dir);
    span = visible_interval(r);
    t = span.x;
    if (!cinematic_track(r, t, span.y, false, T, m, rng)) {
      break;     /* it leaves the medium: the World's light was counted by the estimate above */
    }
    world += t * dir;
  }
  acc.cinematic.L = L;
  return t_hit;
}

/* The camera path's radiance, composited where it collided (opacity 1: what lies behind is hidden
 * for this sample); the collision sets the depth where nothing in front did. */
void cinematic_finish(inout Composite acc)
{
  if (!acc.cinematic.hit) {
    return;
  }
  acc.C += (1.0 - acc.A) * acc.cinematic.L;
  acc.A = 1.0;
  if (acc.depth == FAR_DEPTH) {
    acc.depth = acc.cinematic.depth;
  }
}
