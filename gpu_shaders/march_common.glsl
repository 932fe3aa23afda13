/* The ray march's common part: the pixel's ray, volume sampling, macro cells, depth, and the
 * colour accumulated along the ray. FAR_DEPTH, OPAQUE_ENOUGH and the other shared numbers are
 * defines from constants.py (the package root). */

#define NO_HIT 1.0e30            /* ray parameter of an event that does not happen */

bool is_hit(float t)
{
  return t < 1.0e29;
}

/* RARELY(c) { ... } runs its block once where c holds: for work few pixels need. llvmpipe runs a
 * branch's code for all 8 pixels it shades together even where none takes it, but it skips a loop
 * that none enters, so the block is a loop of at most one pass. Its block must not break or continue
 * an outer loop. */
#define RARELY(c) for (int rarely_pass = (c) ? 0 : 1; rarely_pass < 1; rarely_pass++)

/* The count n as the compiler cannot know it (frame.dims.w, the march's step limit, is never
 * negative), so that a loop to it stays a loop: unrolled, a big body (the labels' pick, bisection and
 * gradient) is compiled once a turn, and on llvmpipe so much more code slows every pixel of the pass,
 * even those that never run it (the labels' frame 1.24x a plain one unrolled, 1.10x as loops). */
#define NOT_UNROLLED(n) ((n) + min(0, int(frame.dims.w)))

uint pcg_hash(uint v)
{
  uint state = v * 747796405u + 2891336453u;
  uint word = ((state >> ((state >> 28u) + 4u)) ^ state) * 277803737u;
  return (word >> 22u) ^ word;
}

/* The ray start offset in [0, 1) of a pixel, frame and sample (frame.sampling.x): sample 0 is the
 * frame's own jitter, so a one-sample frame is unchanged; later samples of an accumulation get
 * independent offsets, still a function of the frame alone (frame N alone equals frame N of an
 * animation). reference/mida.py jitter is the twin. */
float pixel_jitter(uvec2 px, uint frame_number)
{
  uint seed = frame_number ^ (uint(frame.sampling.x) * 2654435769u);
  uint h = pcg_hash(px.x + pcg_hash(px.y + pcg_hash(seed)));
  return float(h >> 8u) / 16777216.0;
}

/* The pixel's ray: t in world units from the near plane, the same t in world and index space. */
struct Ray {
  vec2 ndc;
  vec3 origin;                   /* world, on the near plane */
  vec3 dir;                      /* world, unit length */
  vec3 o_i;                      /* the ray in index space */
  vec3 d_i;
  vec3 inv_d;
  float t_enter;                 /* the voxel box [-0.5, n - 0.5], within the near and far planes */
  float t_exit;
};

Ray pixel_ray(vec2 full_px)
{
  Ray r;
  r.ndc = full_px / frame.pixels.zw * 2.0 - 1.0;
  vec4 near_h = frame.ndc_to_world * vec4(r.ndc, -1.0, 1.0);
  vec4 far_h = frame.ndc_to_world * vec4(r.ndc, 1.0, 1.0);
  r.origin = near_h.xyz / near_h.w;
  vec3 segment = far_h.xyz / far_h.w - r.origin;
  float seg_len = length(segment);
  r.dir = segment / seg_len;
  r.o_i = (frame.world_to_index * vec4(r.origin, 1.0)).xyz;
  r.d_i = (frame.world_to_index * vec4(r.dir, 0.0)).xyz;
  r.inv_d = 1.0 / r.d_i;
  vec3 t_a = (-0.5 - r.o_i) * r.inv_d;
  vec3 t_b = (frame.dims.xyz - 0.5 - r.o_i) * r.inv_d;
  vec3 t_lo = min(t_a, t_b);
  vec3 t_hi = max(t_a, t_b);
  r.t_enter = max(max(max(t_lo.x, t_lo.y), t_lo.z), 0.0);
  r.t_exit = min(min(min(t_hi.x, t_hi.y), t_hi.z), seg_len);
  if (frame.meshes.z < 0.5) {
    r.t_exit = -1.0;     /* no volume: this pass only composites the meshes */
  }
  return r;
}

/* View depth of the ray's point at t (positive in front of the camera). */
float view_depth(Ray r, float t)
{
  return -dot(frame.view_z_row, vec4(r.origin + t * r.dir, 1.0));
}

/* Ray parameter of a window depth in the rect (1 = nothing there). */
float depth_to_t(float window_depth, Ray r)
{
  if (window_depth >= 1.0) {
    return NO_HIT;
  }
  vec4 h = frame.ndc_to_world * vec4(r.ndc, window_depth * 2.0 - 1.0, 1.0);
  return dot(h.xyz / h.w - r.origin, r.dir);
}

#ifdef BRICKS
float sample_brick(int brick, vec3 uvw);

/* A volume split into BRICKS textures (volume/bricks.py): brick b along an axis holds voxels
 * b S .. b S + S, so the trilinear footprint of a sample lies in the one brick it is read from. */
float sample_volume(vec3 p)
{
  vec3 n = frame.dims.xyz;
  p = clamp(p, vec3(0.0), n - 1.0);
  vec3 stride = frame.bricks.xyz;
  ivec3 counts = ivec3(frame.brick_counts.xyz);
  ivec3 b = min(ivec3(p / stride), counts - 1);
  vec3 first = vec3(b) * stride;
  vec3 uvw = ((p - first + 0.5) / min(stride + 1.0, n - first)).zyx;
  return sample_brick((b.x * counts.y + b.y) * counts.z + b.z, uvw);   /* gpu_shaders.brick_dispatch */
}
#else
float sample_volume(vec3 p)
{
  vec3 n = frame.dims.xyz;
  p = clamp(p, vec3(0.0), n - 1.0);
  vec3 uvw = (p + 0.5) / n;
  /* numpy [i, j, k] is C-ordered, so k is the texture's fastest (x) axis; level 0 named (the
   * texture has no other), so llvmpipe computes no derivatives for a level of detail */
  return textureLod(volume_tex, uvw.zyx, 0.0).r;
}
#endif

/* The voxels around index position p, clamped to the box as sample_volume clamps (the label maps'
 * trilinear lookups: labels.glsl, modes/labels.glsl; twin reference/labels.py corners): corner
 * c = 4 di + 2 dj + dk is voxel corner_voxel(lo, hi, c), held at the top voxel on the box's last
 * face, of trilinear weight corner_weight(f, c). */
void voxel_cell(vec3 p, out ivec3 lo, out ivec3 hi, out vec3 f)
{
  vec3 n = frame.dims.xyz;
  p = clamp(p, vec3(0.0), n - 1.0);
  vec3 b = floor(p);
  f = p - b;
  lo = ivec3(b);
  hi = min(lo + 1, ivec3(n) - 1);
}

bvec3 corner_upper(int c)
{
  return bvec3((c & 4) != 0, (c & 2) != 0, (c & 1) != 0);
}

ivec3 corner_voxel(ivec3 lo, ivec3 hi, int c)
{
  return lo + ivec3(corner_upper(c)) * (hi - lo);
}

float corner_weight(vec3 f, int c)
{
  vec3 t = mix(1.0 - f, f, corner_upper(c));
  return t.x * t.y * t.z;
}

/* Macro cell of a sample position (volume/macro.py): cells of edge B (per axis) cover clamped
 * positions [c B, (c + 1) B); the outermost cells reach to the box faces. */
ivec3 cell_of(vec3 p)
{
  vec3 pc = clamp(p, vec3(0.0), frame.dims.xyz - 1.0);
  return min(ivec3(pc / frame.cell_edges.xyz), ivec3(frame.cells.xyz) - 1);
}

/* The empty reach of a cell from its texel (volume_cache.cells_texture): a cell no style of the
 * pass sees holds (+inf, -(reach + 1) 2^100), which every style's test finds empty; 0 for the
 * others. */
int cell_reach_of(vec2 values)
{
  return values.x > values.y && values.y <= -REACH_UNIT ? int(-values.y * (1.0 / REACH_UNIT)) - 1 : 0;
}

/* Ray parameter where the ray leaves the block of cells within reach cells of cell along every
 * axis (reach 0: the cell itself; cells are entered front to back). */
float block_exit(ivec3 cell, int reach, Ray r)
{
  ivec3 first = cell - reach;
  ivec3 last = cell + reach;
  vec3 lo = vec3(first) * frame.cell_edges.xyz;
  vec3 hi = vec3(last) * frame.cell_edges.xyz + frame.cell_edges.xyz;
  lo = mix(lo, vec3(-1.0e30), lessThanEqual(first, ivec3(0)));
  hi = mix(hi, vec3(1.0e30), greaterThanEqual(last, ivec3(frame.cells.xyz) - 1));
  vec3 t_far = max((lo - r.o_i) * r.inv_d, (hi - r.o_i) * r.inv_d);
  return min(min(t_far.x, t_far.y), t_far.z);
}

/* Ray parameter where the ray leaves the cell. */
float cell_exit(ivec3 cell, Ray r)
{
  return block_exit(cell, 0, r);
}

#ifdef WITH_CUTTERS
vec2 cut_interval(Ray r);      /* cutters.glsl: what the cutters that keep one interval keep of the ray */
bool cut_hides(vec3 world);    /* cutter_shapes.glsl: whether a HIDE cutter cuts the point away */
#endif

/* The ray's part inside the box of the macro cells some style can see (x > y: none), within kept (what
 * the cutters keep of the ray; the ray's samples stay on its grid from t_enter). */
vec2 visible_interval_kept(Ray r, vec2 kept)
{
  vec3 v_a = (frame.visible_lo.xyz - r.o_i) * r.inv_d;
  vec3 v_b = (frame.visible_hi.xyz - r.o_i) * r.inv_d;
  vec3 v_lo = min(v_a, v_b);
  vec3 v_hi = max(v_a, v_b);
  float t_visible = max(max(max(v_lo.x, v_lo.y), v_lo.z), r.t_enter);
  float t_visible_end = min(r.t_exit, min(min(v_hi.x, v_hi.y), v_hi.z));
  if (frame.visible_lo.x > frame.visible_hi.x) {
    t_visible_end = -1.0;   /* no cell is visible */
  }
  return vec2(max(t_visible, kept.x), min(t_visible_end, kept.y));
}

/* visible_interval_kept within what the cutters keep of the ray (all of it without cutters). */
vec2 visible_interval(Ray r)
{
#ifdef WITH_CUTTERS
  return visible_interval_kept(r, cut_interval(r));
#else
  return visible_interval_kept(r, vec2(-NO_HIT, NO_HIT));
#endif
}

/* What the ray has gathered, front to back: premultiplied colour, opacity and the first visible
 * depth, carried across regions; then the per-ray state of each mode the pass draws, a member
 * named after the mode (acc.<mode>: its struct <Mode>State, declared with its init in
 * modes/<mode>.glsl).
 * gpu_shaders.raymarch_source writes in the members of the pass's modes alone: llvmpipe pays for
 * state it carries. */
struct Composite {
  vec3 C;                        /* premultiplied colour */
  float A;                       /* opacity */
  float depth;                   /* view depth of the first visible sample, FAR_DEPTH until one */
MODE_STATES
};

/* Written by gpu_shaders.region_dispatch for the pass's modes: */
void regions_init(inout Composite acc);        /* each mode's state as its <mode>_init leaves it */
/* Whatever scales C (MIDA's beta) scales with it the colour some mode adds in its finish: the
 * weight deferred_w of each mode in use that defers a colour (Mode.defers_colour, the isosurface). */
void composite_scale_deferred(inout Composite acc, float beta);
/* Whether a region's mode traces the ray itself (Mode.traces_ray: the path tracer). */
bool region_traced(bool inside);
/* Written in mida_raymarch.frag, after the envelopes: whether any point (index position p, world
 * position) lies in the inside region, as the march decides along a camera ray (for the paths a
 * tracing mode follows). */
bool region_inside_at(vec3 p, vec3 world);

Composite composite_empty()
{
  Composite acc;
  acc.C = vec3(0.0);
  acc.A = 0.0;
  acc.depth = FAR_DEPTH;
  regions_init(acc);
  return acc;
}

/* Composite a sample of colour c and opacity a front to back (DVR's step, the envelope surface). */
void composite_sample(inout Composite acc, vec3 c, float a)
{
  acc.C += (1.0 - acc.A) * a * c;
  acc.A += (1.0 - acc.A) * a;
}

/* Blend a premultiplied colour under what is in front of it (mesh layers), at ray parameter t. */
void blend_under(inout Composite acc, vec4 rgba, Ray r, float t)
{
  acc.C += (1.0 - acc.A) * rgba.rgb;
  acc.A += (1.0 - acc.A) * rgba.a;
  if (acc.depth == FAR_DEPTH && rgba.a > 0.0) {
    acc.depth = view_depth(r, t);
  }
}

/* A region's style: the vec4 that its mode packs (modes/<mode>.py pack: range and color, params
 * and gains for the modes that need more) and reads, the shading capability's two (modes/shading.py
 * pack: lighting = (shaded, gradient-opacity weight, scene lights, 0), shading = Blinn-Phong's
 * ambient, diffuse, specular, shininess), and the row of the pass's lookup texture that holds the
 * region's colour ramp (0 outside, 1 inside). */
struct Style {
  vec4 range;
  vec4 color;
  vec4 params;
  vec4 lighting;
  vec4 shading;
  vec4 gains;
  vec4 illumination;             /* the shading's: shadow strength, ambient occlusion strength (modes/shading.py) */
  int lut_row;
};

/* The classify test of the modes that see one interval of values (MIDA, MIP and MinIP their range,
 * DVR the span of its ramp's non-zero opacity): a macro cell's [min, max] meets it, a sample's value
 * lies in it. An empty range, packed with 1 / width = 0, sees nothing. */
bool interval_sees(vec2 interval, float inverse_width, vec2 min_max)
{
  return inverse_width != 0.0 && min_max.y >= interval.x && min_max.x <= interval.y;
}

bool interval_visible(vec2 interval, float inverse_width, float v)
{
  return !(v < interval.x || v > interval.y || inverse_width == 0.0);
}

Style region_style(bool inside)
{
  return inside ? Style(frame.inside_range, frame.inside_color, frame.inside_params, frame.inside_lighting,
                        frame.inside_shading, frame.inside_gains, frame.inside_illumination, 1)
                : Style(frame.outside_range, frame.outside_color, frame.outside_params, frame.outside_lighting,
                        frame.outside_shading, frame.outside_gains, frame.outside_illumination, 0);
}

/* One sample as a mode's accumulate sees it. */
struct Sample {
  vec3 p;                        /* index-space position */
  vec3 dp;                       /* index-space step: the previous grid point is p - dp */
  float t;                       /* ray parameter (world units) */
  float step;                    /* step length, world units */
  float exponent;                /* step / smallest voxel edge (opacity correction) */
  vec3 origin;                   /* the ray, world (for depths and lighting) */
  vec3 dir;
};

/* View depth of the point at ray parameter t of the sample's ray. */
float sample_depth(Sample x, float t)
{
  return -dot(frame.view_z_row, vec4(x.origin + t * x.dir, 1.0));
}

/* The style's colour ramp at normalised value f in [0, 1]: LUT_SIZE texels over the range, linear
 * between texel centres (read by hand, so the numpy twin interpolates exactly as here). */
vec4 ramp_at(Style s, float f)
{
  float x = clamp(f, 0.0, 1.0) * float(LUT_SIZE - 1);
  int i = min(int(x), LUT_SIZE - 2);
  vec4 a = texelFetch(lut_tex, ivec2(i, s.lut_row), 0);
  vec4 b = texelFetch(lut_tex, ivec2(i + 1, s.lut_row), 0);
  return mix(a, b, x - float(i));
}

/* The volume's gradient at p: central differences one voxel apart, index space (value per voxel x 2).
 * WITH_GRADIENT_TEXTURE: one fetch of the differences at the voxel centres (engine/volume_cache.py
 * gradient_texture, times 2^alpha), which trilinear interpolation turns into the same differences of
 * the interpolated volume; in the outer half voxel, where those clamp at the face, the factor
 * min(p + 1, n - p) makes them equal too (twin: reference/shading.py index_gradient). */
#ifdef WITH_GRADIENT_TEXTURE
vec3 index_gradient(vec3 p)
{
  vec3 n = frame.dims.xyz;
  vec4 t = textureLod(gradient_tex, ((clamp(p, vec3(0.0), n - 1.0) + 0.5) / n).zyx, 0.0);
  return ldexp(t.xyz, ivec3(-int(round(t.w)))) * clamp(min(p + 1.0, n - p), 0.0, 1.0);
}
#else
vec3 index_gradient(vec3 p)
{
  return vec3(sample_volume(p + vec3(1.0, 0.0, 0.0)) - sample_volume(p - vec3(1.0, 0.0, 0.0)),
              sample_volume(p + vec3(0.0, 1.0, 0.0)) - sample_volume(p - vec3(0.0, 1.0, 0.0)),
              sample_volume(p + vec3(0.0, 0.0, 1.0)) - sample_volume(p - vec3(0.0, 0.0, 1.0)));
}
#endif

/* Unit world-space normal of an index-space gradient, zero where it vanishes. */
vec3 world_normal(vec3 g)
{
  vec3 n = transpose(mat3(frame.world_to_index)) * g;
  float len = length(n);
  return len > 1.0e-20 ? n / len : vec3(0.0);
}

/* Gradient-magnitude opacity modulation: the factor on a sample's opacity, 1 at weight 0; at
 * weight 1 it rises from 0 (flat) to 1 at GRADIENT_FULL_OPACITY of the range (inv_width) per voxel. */
float gradient_opacity(vec3 g, float weight, float inv_width)
{
  float per_voxel = 0.5 * length(g) * inv_width;
  return mix(1.0, min(per_voxel / GRADIENT_FULL_OPACITY, 1.0), weight);
}

/* Blinn-Phong, two-sided (the normal turned towards the viewer): k = (ambient, diffuse, specular,
 * shininess); lit by the scene's lights (frame.light_*) when scene_lights and the scene has some
 * (and WITH_SCENE_LIGHTS compiles them in: modes/shading.py features), else by a white headlight of
 * strength 1. shadow: the first SHADOW_LIGHTS scene lights' factors,
 * occlusion: the ambient term's and the headlight's (light_sample; 1 in blinn_phong). */
vec3 blinn_phong_shadowed(vec3 c, vec3 n, vec3 pos, vec3 ray_dir, vec4 k, bool scene_lights, vec4 shadow,
                          float occlusion)
{
  vec3 v = -ray_dir;
  n = dot(n, v) < 0.0 ? -n : n;
  vec3 result = k.x * c * occlusion;
#ifdef WITH_SCENE_LIGHTS    /* compiled in only where a style is lit by them: with the loop, though no pixel
                               runs it, a headlit frame took llvmpipe 1.4x as long (docs/benchmarks.md) */
  /* their count a define, frame.lights.x's: the loop unrolls (llvmpipe: a sun-lit frame 0.8x as long) */
  int count = scene_lights ? SCENE_LIGHT_COUNT : 0;
#else
  int count = 0;
#endif
  if (count == 0) {
    float nl = max(dot(n, v), 0.0);
    result += occlusion * (k.y * nl * c + (nl > 0.0 ? k.z * pow(nl, k.w) : 0.0));
  }
#ifdef WITH_SCENE_LIGHTS
  for (int i = 0; i < count; i++) {
    vec4 lp = frame.light_pos[i];
    vec4 lc = frame.light_color[i];
    vec3 l = lp.xyz;
    vec3 e = lc.rgb;
    if (lp.w > 0.5) {
      vec3 to_light = lp.xyz - pos;
      float d2 = max(dot(to_light, to_light), 1.0e-12);
      l = to_light * inversesqrt(d2);
      e /= d2;
      if (lp.w > 1.5) {
        vec4 ld = frame.light_dir[i];
        e *= smoothstep(0.0, 1.0, (dot(-l, ld.xyz) - lc.w) / ld.w);
      }
    }
    e *= i < SHADOW_LIGHTS ? shadow[i] : 1.0;
    float nl = max(dot(n, l), 0.0);
    float nh = max(dot(n, normalize(l + v)), 0.0);
    result += e * (k.y * nl * c + (nl > 0.0 ? k.z * pow(nh, k.w) : 0.0));
  }
#endif
  return result;
}

vec3 blinn_phong(vec3 c, vec3 n, vec3 pos, vec3 ray_dir, vec4 k, bool scene_lights)
{
  return blinn_phong_shadowed(c, n, pos, ray_dir, k, scene_lights, vec4(1.0), 1.0);
}

#ifdef WITH_ILLUMINATION
/* The illumination volume at a world position (engine/illumination.py; twin reference/illumination.py):
 * the first SHADOW_LIGHTS scene lights' transmittance in rgb, the ambient occlusion in a, over the
 * volume's box, linear between its texel centres. */
vec4 illumination_at(vec3 pos)
{
  vec3 p = (frame.world_to_index * vec4(pos, 1.0)).xyz;
  return textureLod(illum_tex, ((p + 0.5) / frame.dims.xyz).zyx, 0.0);
}
#endif

/* A style's Blinn-Phong lighting of a sample colour c with normal n (the shading modes call it):
 * where the style reads the illumination volume (WITH_ILLUMINATION, its illumination member), its
 * scene lights are attenuated by their transmittance (mix(1, T, shadow strength)) and its ambient term
 * and headlight by the occlusion (mix(1, AO, AO strength)): one texture fetch a sample. */
vec3 light_sample(Style s, vec3 c, vec3 n, vec3 pos, vec3 ray_dir)
{
  vec4 shadow = vec4(1.0);
  float occlusion = 1.0;
#ifdef WITH_ILLUMINATION    /* compiled in only where a style reads it */
  if (s.illumination.x > 0.0 || s.illumination.y > 0.0) {
    vec4 light = illumination_at(pos);
    shadow = mix(vec4(1.0), light, s.illumination.x);
    occlusion = mix(1.0, light.a, s.illumination.y);
  }
#endif
  /* one Blinn-Phong for both (inlined twice, it cost the shadowed frame about a third) */
  return blinn_phong_shadowed(c, n, pos, ray_dir, s.shading, s.lighting.z > 0.5, shadow, occlusion);
}

#ifdef WITH_CUT_NORMALS
vec3 cut_normal_blend(Sample x, vec3 n);     /* cut_normals.glsl: next to a cut, the cut's normal */
#endif

/* A shading mode's sample colour and opacity factor at x: lighting.x shades, lighting.y modulates
 * the opacity by the gradient's magnitude (a uniform choice of the style, so every pixel takes the same
 * branch; WITH_SHADING compiles it in). */
vec3 shade_sample(Style s, Sample x, vec3 c, inout float alpha_factor)
{
#ifdef WITH_SHADING    /* compiled in only where a style shades: llvmpipe would pay for it at every sample */
  if (s.lighting.x > 0.5 || s.lighting.y > 0.0) {
    vec3 g = index_gradient(x.p);
    alpha_factor = gradient_opacity(g, s.lighting.y, s.range.z);
    if (s.lighting.x > 0.5) {
#ifdef WITH_CUT_NORMALS
      c = light_sample(s, c, cut_normal_blend(x, world_normal(g)), x.origin + x.t * x.dir, x.dir);
#else
      c = light_sample(s, c, world_normal(g), x.origin + x.t * x.dir, x.dir);
#endif
    }
  }
#endif
  return c;
}
