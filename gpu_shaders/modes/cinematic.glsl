/* Cinematic: Monte Carlo volumetric path tracing of the medium its regions hold (in the spirit of
 * Kroes et al. 2012, Exposure Render). It takes over the whole ray (Mode.traces_ray): its trace runs
 * once per ray before the march, and the march leaves its regions' samples alone.
 * The medium: extinction density x ramp opacity per world unit, single-scattering albedo the ramp's
 * colour, Henyey-Greenstein phase of anisotropy g, in the style of the region each point lies in
 * (region_inside_at); a region of another mode holds no medium. Distances are drawn by delta tracking
 * (the camera ray, each bounce) and shadow rays weighed by ratio tracking, both against the majorant of
 * each macro cell (majorant_cells_tex: cells_tex's [min, max] through the styles' majorant tables,
 * modes/cinematic.py cell_majorants), so that empty cells cost
 * one step and dense ones do not shorten the steps elsewhere. At each collision the path scatters by
 * the phase function or, with the probability of Kroes' hybrid (1 - exp(-25 surface^3 m), m the
 * gradient's magnitude, fractions of the range per voxel), by a surface BRDF about the gradient's
 * normal (Lambert in the ramp's colour plus a normalised Blinn-Phong lobe). Then next-event estimation to the
 * scene's lights (sun, point, spot, area; frame.light_*, a point drawn on each light's extent,
 * frame.light_shape: soft shadows) and to the World (frame.world, or its environment texture
 * world_tex with WITH_WORLD_TEXTURE; one direction drawn from the phase function or the cosine lobe),
 * then a bounce drawn the same way, up to the style's maximum. A camera ray whose path collides hides what lies behind the collision (its radiance is
 * composited there, opacity 1, in the finish); one that passes through lets it show, so the mean over
 * samples is the medium's scattered light plus its transmittance times what lies behind.
 * WITH_MESH_MEDIUM: the scene's meshes absorb the bounces' and shadow rays (cinematic_mesh_sigma); the
 * camera ray meets them as the march does (their depth layers).
 * Random numbers: a PCG stream per pixel, frame and sample (frame.march.w, frame.sampling.x), so that a
 * frame is the same whoever renders it. The numpy twin is reference/modes/cinematic.py; the style is
 * packed by modes/cinematic.py:
 *   range = (low, high, 1 / (high - low) or 0 when it draws nothing, density)
 *   color = (lowest and highest value where the ramp's opacity may be > 0 (hull), anisotropy g,
 *            maximum scattering events of a path)
 *   params = (25 surface^3: 0 phase function only, Lambert weight 1 - s, Blinn-Phong weight s, exponent)
 *   frame.<region>_majorant: density x the ramp's largest opacity over each MAJORANT_BINS-th of the range
 *   (read through majorant_cells_tex, the cells' majorants) */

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

/* q.x b1 + q.y b2, where b1, b2 complete the unit vector axis to an orthonormal frame (twin:
 * reference/modes/cinematic.py _frame). */
vec3 cinematic_tangent(vec3 axis, vec2 q)
{
  vec3 b1 = normalize(cross(axis, abs(axis.x) > 0.9 ? vec3(0.0, 1.0, 0.0) : vec3(1.0, 0.0, 0.0)));
  return q.x * b1 + q.y * cross(axis, b1);
}

/* The unit vector at cosine cos_t from axis and azimuth phi about it. */
vec3 cinematic_around(vec3 axis, float cos_t, float phi)
{
  float sin_t = sqrt(max(0.0, 1.0 - cos_t * cos_t));
  return normalize(cos_t * axis + sin_t * cinematic_tangent(axis, vec2(cos(phi), sin(phi))));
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
  float phi = 2.0 * CINEMATIC_PI * cinematic_random(rng);
  return cinematic_around(dir, cos_t, phi);
}

/* The medium at a point: its extinction (per world unit), albedo, phase anisotropy and bounce limit,
 * in the style of the region the point lies in (nothing in a region of another mode). */
struct CinematicMedium {
  float sigma;
  vec3 albedo;
  float g;
  int bounces;
  vec4 surface;                  /* the style's params: the hybrid's scale, the BRDF's weights */
  float inv_w;                   /* 1 / (high - low) of the style's range */
};

#ifdef WITH_MESH_MEDIUM
/* The scene's meshes' extinction at index position p (engine/illumination.py MeshMedium: their surfaces
 * over the illumination grid, the texel nearest p): they block the paths' rays as an absorber. */
float cinematic_mesh_sigma(vec3 p)
{
  vec3 m = vec3(textureSize(meshes_tex, 0).zyx);
  ivec3 q = ivec3(clamp(floor((p + 0.5) * m / frame.dims.xyz), vec3(0.0), m - 1.0));
  return texelFetch(meshes_tex, q.zyx, 0).r;
}
#endif

/* meshes: the scene's meshes absorb there too (not for the camera ray, which meets them rasterised). */
CinematicMedium cinematic_medium(vec3 p, vec3 world, bool meshes)
{
  CinematicMedium m = CinematicMedium(0.0, vec3(0.0), 0.0, 0, vec4(0.0), 0.0);
  bool inside = region_inside_at(p, world);
  bool cut_away = false;
#ifdef WITH_CUTTERS
  cut_away = cut_hides(world);     /* a hole's medium too, which no ray's interval leaves out */
#endif
  if (region_traced(inside) && !cut_away) {
    Style s = region_style(inside);
    float v = sample_volume(p);
    if (cinematic_visible(s, v)) {
      vec4 rgba = ramp_at(s, (v - s.range.x) * s.range.z);
      m = CinematicMedium(s.range.w * rgba.a, rgba.rgb, s.color.z, int(s.color.w), s.params, s.range.z);
    }
  }
#ifdef WITH_MESH_MEDIUM
  float mesh = meshes ? cinematic_mesh_sigma(p) : 0.0;
  if (mesh > 0.0) {
    m.albedo *= m.sigma / (m.sigma + mesh);     /* the scattering share of the collisions there */
    m.sigma += mesh;
  }
#endif
  return m;
}

/* Walk r from t towards t_end cell by cell, drawing tentative collisions at each cell's majorant
 * (empty cells, and the empty block around them, are crossed in one step). Delta tracking (shadow
 * false): stops at the first real collision (true; t and m there). Ratio tracking (shadow true):
 * multiplies T by each tentative collision's null probability (Russian roulette below 0.1). */
bool cinematic_track(Ray r, inout float t, float t_end, bool shadow, bool meshes, inout float T,
                     out CinematicMedium m, inout uint rng)
{
  int limit = 4 * int(frame.dims.w) + 64;
  float nudge = 1.0e-4 * frame.march.x;     /* into the cell ahead, at a cell boundary */
  for (int i = 0; i < limit && t < t_end; i++) {
    ivec3 cell = cell_of(r.o_i + (t + nudge) * r.d_i);
    vec2 values = texelFetch(cells_tex, cell.zyx, 0).rg;
    float mu = texelFetch(majorant_cells_tex, cell.zyx, 0).r;   /* modes/cinematic.py cell_majorants */
    float t_cell = min(block_exit(cell, mu > 0.0 ? 0 : cell_reach_of(values), r), t_end);
    float t_next = mu > 0.0 ? t - log(1.0 - cinematic_random(rng)) / mu : NO_HIT;
    if (t_next >= t_cell) {
      t = max(t_cell, t + nudge);
      continue;
    }
    t = t_next;
    m = cinematic_medium(r.o_i + t * r.d_i, r.origin + t * r.dir, meshes);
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
  cinematic_track(r, t, min(span.y, distance), true, true, T, m, rng);
  return T;
}

/* A unit vector about axis within the cone of cosine cos_max, uniform over its solid angle. */
vec3 cinematic_cone(vec3 axis, float cos_max, inout uint rng)
{
  float cos_t = 1.0 - cinematic_random(rng) * (1.0 - cos_max);
  float phi = 2.0 * CINEMATIC_PI * cinematic_random(rng);
  return cinematic_around(axis, cos_t, phi);
}

/* A point of the unit disk, uniform over its area. */
vec2 cinematic_disk(inout uint rng)
{
  float r = sqrt(cinematic_random(rng));
  float phi = 2.0 * CINEMATIC_PI * cinematic_random(rng);
  return r * vec2(cos(phi), sin(phi));
}

/* Scene light i seen from a world point: the unit direction l towards a point drawn on its extent
 * (frame.light_shape), the irradiance e it sends there across a surface facing it, and the distance
 * (NO_HIT for a sun). A sphere light is sampled on its disk facing the point, an area light on its
 * rectangle or ellipse (its intensity AREA_INTENSITY x the point's along its normal, times the cosine). */
void cinematic_light(int i, vec3 world, inout uint rng, out vec3 l, out vec3 e, out float distance)
{
  vec4 lp = frame.light_pos[i];
  vec4 lc = frame.light_color[i];
  vec4 shape = frame.light_shape[i];
  l = lp.xyz;
  e = lc.rgb;
  distance = NO_HIT;
  if (lp.w < 0.5) {
    if (shape.x > 0.5) {
      l = cinematic_cone(l, shape.y, rng);
    }
    return;
  }
  vec3 target = lp.xyz;
  if (shape.x > 2.5) {
    vec2 q = shape.x > 3.5 ? cinematic_disk(rng)
                           : vec2(2.0 * cinematic_random(rng) - 1.0, 2.0 * cinematic_random(rng) - 1.0);
    target += q.x * frame.light_u[i].xyz + q.y * frame.light_v[i].xyz;
  }
  else if (shape.x > 1.5) {
    vec2 q = shape.y * cinematic_disk(rng);
    target += cinematic_tangent(normalize(lp.xyz - world), q);
  }
  vec3 to_light = target - world;
  float d2 = max(dot(to_light, to_light), 1.0e-12);
  distance = sqrt(d2);
  l = to_light / distance;
  e /= d2;
  if (lp.w > 1.5) {
    vec4 ld = frame.light_dir[i];
    e *= smoothstep(0.0, 1.0, (dot(-l, ld.xyz) - lc.w) / ld.w);
  }
  if (shape.x > 2.5) {
    vec3 normal = cross(frame.light_u[i].xyz, frame.light_v[i].xyz);   /* it shines along -normal */
    e *= shape.y * max(dot(l, normalize(normal)), 0.0);
  }
}

/* The World's radiance arriving from direction w (travelling -w): its environment map at the nearest
 * texel (reference/environment.py's mapping, Cycles' equirectangular), or its colour. */
vec3 cinematic_world(vec3 w)
{
#ifdef WITH_WORLD_TEXTURE
  ivec2 size = textureSize(world_tex, 0);
  float u = 0.5 - atan(w.y, w.x) / (2.0 * CINEMATIC_PI);
  u -= floor(u);
  float v = 0.5 + asin(clamp(w.z, -1.0, 1.0)) / CINEMATIC_PI;
  ivec2 texel = min(ivec2(vec2(u, v) * vec2(size)), size - 1);
  return texelFetch(world_tex, texel, 0).rgb;
#else
  return frame.world.rgb;
#endif
}

bool cinematic_world_dark()
{
#ifdef WITH_WORLD_TEXTURE
  return false;
#else
  return max(frame.world.r, max(frame.world.g, frame.world.b)) <= 0.0;
#endif
}

/* The surface BRDF of the hybrid (per steradian) at normal n, towards the viewer v, from the light l:
 * Lambert (albedo x (1 - s) / pi) plus a normalised Blinn-Phong lobe (s (k + 8) / 8 pi cos^k of the
 * half vector). k = params: (hybrid scale, 1 - s, s, exponent), s the style's surface_specular. */
vec3 cinematic_brdf(vec3 n, vec3 v, vec3 l, vec3 albedo, vec4 k)
{
  if (dot(n, l) <= 0.0) {
    return vec3(0.0);
  }
  float nh = max(dot(n, normalize(l + v)), 0.0);
  return albedo * (k.y / CINEMATIC_PI) + vec3(k.z * (k.w + 8.0) / (8.0 * CINEMATIC_PI) * pow(nh, k.w));
}

/* A direction about n, cosine-distributed (pdf cos / pi). */
vec3 cinematic_cosine(vec3 n, inout uint rng)
{
  vec2 q = cinematic_disk(rng);
  return normalize(cinematic_tangent(n, q) + sqrt(max(0.0, 1.0 - dot(q, q))) * n);
}

/* Kroes' hybrid at a collision: whether it scatters by the surface BRDF (probability 1 - exp(-params.x
 * m), m the gradient's magnitude in fractions of the range per voxel; no draw at all where the style
 * has no surface part), and the normal, turned towards where the path came from. */
bool cinematic_surface(CinematicMedium m, vec3 world, vec3 dir, inout uint rng, out vec3 n)
{
  n = vec3(0.0);
  if (m.surface.x <= 0.0) {
    return false;
  }
  vec3 g = index_gradient((frame.world_to_index * vec4(world, 1.0)).xyz);
  float per_voxel = 0.5 * length(g) * m.inv_w;
  if (cinematic_random(rng) >= 1.0 - exp(-m.surface.x * per_voxel)) {
    return false;
  }
  n = world_normal(g);
  n = dot(n, dir) > 0.0 ? -n : n;
  return dot(n, n) > 0.5;
}

/* Next-event estimation at a collision: the scene's lights (irradiance x transmittance x the phase
 * function, or at a surface event the BRDF x the cosine) and then the World (one direction drawn from
 * the phase function, its weight phase / pdf = 1, or cosine-distributed about n, weight pi BRDF). One
 * loop, the World its last turn, so that llvmpipe inlines the shadow ray's tracking once. */
vec3 cinematic_direct(vec3 world, vec3 dir, bool surface, vec3 n, CinematicMedium m, inout uint rng)
{
  vec3 L = vec3(0.0);
  int count = int(frame.lights.x);
  int turns = cinematic_world_dark() ? count : count + 1;
  for (int i = 0; i < turns; i++) {
    vec3 l, e, f;
    float distance = NO_HIT;
    if (i < count) {
      cinematic_light(i, world, rng, l, e, distance);
      f = surface ? cinematic_brdf(n, -dir, l, m.albedo, m.surface) * max(dot(n, l), 0.0)
                  : vec3(cinematic_phase(dot(dir, l), m.g));
    }
    else {
      l = surface ? cinematic_cosine(n, rng) : cinematic_scatter(dir, m.g, rng);
      f = surface ? CINEMATIC_PI * cinematic_brdf(n, -dir, l, m.albedo, m.surface) : vec3(1.0);
      e = cinematic_world(l);
    }
    if (i == count || max(e.r * f.r, max(e.g * f.g, e.b * f.b)) > 0.0) {
      L += e * f * cinematic_transmittance(world, l, distance, rng);
    }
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
  if (!(span.x < span.y) || !cinematic_track(ray, t, span.y, false, false, T, m, rng)) {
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
    vec3 n;
    bool surface = cinematic_surface(m, world, dir, rng, n);
    if (!surface) {
      beta *= m.albedo;
      if (max(beta.r, max(beta.g, beta.b)) <= 0.0) {
        break;
      }
    }
    /* one call for both events (each call site inlines the shadow rays' tracking) */
    L += beta * cinematic_direct(world, dir, surface, n, m, rng);
    if (bounce == m.bounces) {
      break;
    }
    if (surface) {
      vec3 w = cinematic_cosine(n, rng);
      beta *= CINEMATIC_PI * cinematic_brdf(n, -dir, w, m.albedo, m.surface);
      dir = w;
      if (max(beta.r, max(beta.g, beta.b)) <= 0.0) {
        break;
      }
    }
    else {
      dir = cinematic_scatter(dir, m.g, rng);
    }
    Ray r = cinematic_ray(world, dir);
    span = visible_interval(r);
    t = span.x;
    if (!cinematic_track(r, t, span.y, false, true, T, m, rng)) {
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
