/* MIDA ray march of one volume, composited over the layers behind it (prev_*).
 * Samples are classified inside or outside the envelope (the baked metaball
 * field, brush preview included, and the 2D screen envelope) and drawn with
 * that region's style; the running maximum is carried across regions.
 * With its surface drawn, the 3D envelope cuts the ray into segments: its crossings are searched
 * on the field's own grid (points one field texel apart, skipping macro cells whose field lies
 * wholly on one side, each crossing refined by bisection; reference/mida.py envelope_crossings is
 * the spec), and the volume is marched per segment with that segment's style and no field lookup
 * per sample. Without the surface, samples in straddling cells look the field up one by one.
 * WITH_ENVELOPE compiles the 3D envelope in, WITH_SURFACE its surface as well; without them
 * the shader is the plain MIDA march (llvmpipe pays for code in the loop even where it is skipped).
 * Equations: DESIGN.md "MIDA"; the numpy twin is reference/mida.py. */

#define FAR_DEPTH 1.0e10
#define OPAQUE_ENOUGH (1.0 - 1.0 / 1024.0)
#define BISECTION_STEPS 4
#define OUTSIDE 0
#define INSIDE 1
#define STRADDLE 2
#if defined(WITH_ENVELOPE) && !defined(WITH_SURFACE)
/* Without the surface, each sample in a macro cell that straddles the threshold is classified by
 * its own field lookup (cheaper than searching the crossings: only samples that are drawn pay). */
#define PER_SAMPLE_REGIONS
#endif

uint pcg_hash(uint v)
{
  uint state = v * 747796405u + 2891336453u;
  uint word = ((state >> ((state >> 28u) + 4u)) ^ state) * 277803737u;
  return (word >> 22u) ^ word;
}

float pixel_jitter(uvec2 px, uint frame_number)
{
  uint h = pcg_hash(px.x + pcg_hash(px.y + pcg_hash(frame_number)));
  return float(h >> 8u) / 16777216.0;
}

float sample_volume(vec3 p)
{
  vec3 n = frame.dims.xyz;
  p = clamp(p, vec3(0.0), n - 1.0);
  vec3 uvw = (p + 0.5) / n;
  /* numpy [i, j, k] is C-ordered, so k is the texture's fastest (x) axis */
  return texture(volume_tex, uvw.zyx).r;
}

float field_at(vec3 p)
{
  vec3 f = frame.envelope.xyz;
  vec3 uvw = clamp((p + 0.5) / frame.dims.xyz, 0.5 / f, 1.0 - 0.5 / f);
  return texture(field_tex, uvw.zyx).r;
}

/* Field gradient at a surface point p (where the field is the threshold): forward differences
 * over one field texel, three lookups. */
vec3 field_gradient(vec3 p, float threshold)
{
  vec3 h = frame.dims.xyz / frame.envelope.xyz; /* one field texel, in voxels */
  return (vec3(field_at(p + vec3(h.x, 0, 0)), field_at(p + vec3(0, h.y, 0)), field_at(p + vec3(0, 0, h.z)))
          - threshold) / h;
}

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

/* Macro cell of a sample position (volume/macro.py): cells cover clamped positions
 * [c B, (c + 1) B); the outermost cells reach to the box faces. */
ivec3 cell_of(vec3 p)
{
  vec3 pc = clamp(p, vec3(0.0), frame.dims.xyz - 1.0);
  return min(ivec3(pc / frame.cells.x), ivec3(frame.cells.yzw) - 1);
}

/* Ray parameter where the ray leaves the cell (cells are entered front to back). */
float cell_exit(ivec3 cell, vec3 o_i, vec3 inv_d)
{
  vec3 lo = vec3(cell) * frame.cells.x;
  vec3 hi = lo + frame.cells.x;
  lo = mix(lo, vec3(-1.0e30), lessThanEqual(cell, ivec3(0)));
  hi = mix(hi, vec3(1.0e30), greaterThanEqual(cell, ivec3(frame.cells.yzw) - 1));
  vec3 t_far = max((lo - o_i) * inv_d, (hi - o_i) * inv_d);
  return min(min(t_far.x, t_far.y), t_far.z);
}

#ifdef WITH_SURFACE
/* The next envelope crossing after search point m (at t0 + m h, on side g) with t <= t_end, or
 * 1e30. Points are tested one by one where their macro cell's field straddles the threshold; a cell
 * wholly on one side gives all its points that side without a lookup. Updates m and g. */
float next_crossing(inout int m, inout bool g, float t0, float h, float t_end, vec3 o_i, vec3 d_i,
                    vec3 inv_d, float threshold)
{
  int m_end = int(floor((t_end - t0) / h)) + 1;      /* the first point past t_end */
  int limit = int(frame.field_march.y);
  bool found = false;
  /* the search loop tests one point per iteration and nothing else (llvmpipe pays for all of a
   * loop's body at every iteration); the bisection runs once, after it */
  for (int it = 0; it < limit && m < m_end && !found; it++) {
    vec3 pb = o_i + (t0 + float(m + 1) * h) * d_i;
    ivec3 cell = cell_of(pb);
    vec2 range = texelFetch(field_cells_tex, cell.zyx, 0).rg;
    bool uniform_side = range.x > threshold || range.y <= threshold;
    bool gb = uniform_side ? range.x > threshold : field_at(pb) > threshold;
    found = gb != g;
    /* no crossing before point m + 1; in a one-sided cell, none before its last point either */
    int last = m + 1;
    if (uniform_side && !found) {
      float t_leave = cell_exit(cell, o_i, inv_d);
      last = max(last, min(int(ceil((t_leave - t0) / h - 1.0e-4)) - 1, m_end));
    }
    m = found ? m : last;
  }
  if (!found) {
    return 1.0e30;
  }
  /* the crossing lies between points m and m + 1 */
  float ta = t0 + float(m) * h;
  float tc = t0 + float(m + 1) * h;
  for (int b = 0; b < BISECTION_STEPS; b++) {
    float tm = 0.5 * (ta + tc);
    if ((field_at(o_i + tm * d_i) > threshold) == g) {
      ta = tm;
    }
    else {
      tc = tm;
    }
  }
  m++;
  g = !g;
  float ts = 0.5 * (ta + tc);
  return ts <= t_end ? ts : 1.0e30;
}
#endif

bool style_sees(vec4 range, vec2 min_max)
{
  return range.z != 0.0 && min_max.y >= range.x && min_max.x <= range.y;
}

/* Ray parameter of a window depth in the rect (1 = nothing there). */
float depth_to_t(float window_depth, vec2 ndc, vec3 origin, vec3 dir)
{
  if (window_depth >= 1.0) {
    return 1.0e30;
  }
  vec4 h = frame.ndc_to_world * vec4(ndc, window_depth * 2.0 - 1.0, 1.0);
  return dot(h.xyz / h.w - origin, dir);
}

vec4 layer_color(int i, ivec2 texel)
{
  return i == 0 ? texelFetch(layer_color0, texel, 0) :
         i == 1 ? texelFetch(layer_color1, texel, 0) : texelFetch(layer_color2, texel, 0);
}

float layer_depth(int i, ivec2 texel)
{
  return i == 0 ? texelFetch(layer_depth0, texel, 0).r :
         i == 1 ? texelFetch(layer_depth1, texel, 0).r : texelFetch(layer_depth2, texel, 0).r;
}

void main()
{
  ivec2 texel = ivec2(gl_FragCoord.xy);
  vec4 behind = texelFetch(prev_color, texel, 0);
  float behind_depth = texelFetch(prev_depth, texel, 0).r;

  vec2 full_px = gl_FragCoord.xy + frame.pixels.xy;
  vec2 ndc = full_px / frame.pixels.zw * 2.0 - 1.0;
  vec4 near_h = frame.ndc_to_world * vec4(ndc, -1.0, 1.0);
  vec4 far_h = frame.ndc_to_world * vec4(ndc, 1.0, 1.0);
  vec3 origin = near_h.xyz / near_h.w;
  vec3 segment = far_h.xyz / far_h.w - origin;
  float seg_len = length(segment);
  vec3 dir = segment / seg_len;

  /* 2D envelope, in uniform control flow for the derivative that draws its edges */
  float screen_value = 0.0;
  bool in_screen_envelope = false;
  if (frame.screen.x > 0.0) {
    vec4 cam = frame.world_to_camera * vec4(origin + dir, 1.0);
    vec2 uv = cam.xy / cam.w * 0.5 + 0.5;
    screen_value = screen_field(uv) - frame.screen.y;
    in_screen_envelope = screen_value > 0.0;
  }
  float screen_edge = fwidth(screen_value);

  vec3 o_i = (frame.world_to_index * vec4(origin, 1.0)).xyz;
  vec3 d_i = (frame.world_to_index * vec4(dir, 0.0)).xyz;
  vec3 inv_d = 1.0 / d_i;
  vec3 t_a = (-0.5 - o_i) * inv_d;
  vec3 t_b = (frame.dims.xyz - 0.5 - o_i) * inv_d;
  vec3 t_lo = min(t_a, t_b);
  vec3 t_hi = max(t_a, t_b);
  float t_enter = max(max(max(t_lo.x, t_lo.y), t_lo.z), 0.0);
  float t_exit = min(min(min(t_hi.x, t_hi.y), t_hi.z), seg_len);

  /* Meshes: opaque ones end the ray; transparent layers are blended where the ray passes them. */
  bool has_meshes = frame.meshes.w > 0.5;
  float t_opaque = has_meshes ? depth_to_t(texelFetch(opaque_depth, texel, 0).r, ndc, origin, dir) : 1.0e30;
  t_exit = min(t_exit, t_opaque);
  bool composite_meshes = frame.meshes.y > 0.5;
  int layers = composite_meshes ? int(frame.meshes.x) : 0;
  int layer = 0;
  float t_layer = layers > 0 ? depth_to_t(layer_depth(0, texel), ndc, origin, dir) : 1.0e30;
  if (frame.meshes.z < 0.5) {
    t_exit = -1.0;     /* no volume: this pass only composites the meshes */
  }

  vec3 C = vec3(0.0);
  float A = 0.0;
  float fmax = 0.0;
  vec3 mip_c = vec3(0.0);
  float mip_gamma = 0.0;
  float depth = FAR_DEPTH;

  /* Clip the samples to the box of the cells some style can see; samples stay on the grid anchored
   * at t_enter. Events (surface crossings, mesh layers) still cover [t_enter, t_exit]. */
  vec3 v_a = (frame.visible_lo.xyz - o_i) * inv_d;
  vec3 v_b = (frame.visible_hi.xyz - o_i) * inv_d;
  vec3 v_lo = min(v_a, v_b);
  vec3 v_hi = max(v_a, v_b);
  float t_visible = max(max(max(v_lo.x, v_lo.y), v_lo.z), t_enter);
  float t_visible_end = min(t_exit, min(min(v_hi.x, v_hi.y), v_hi.z));
  if (frame.visible_lo.x > frame.visible_hi.x) {
    t_visible_end = -1.0;   /* no cell is visible */
  }

  if (t_enter < t_exit) {
    float step_len = frame.march.x;
    float exponent = frame.march.y;
    float jit = frame.march.z > 0.5 ? pixel_jitter(uvec2(full_px), uint(frame.march.w)) : 0.0;
    int max_steps = int(frame.dims.w);
    /* Only pure DVR (gamma = -1 in both regions, beta always 1) may stop on opacity alone. */
    bool stop_on_opacity = frame.outside_range.w <= -1.0 && frame.inside_range.w <= -1.0;

    bool inside = in_screen_envelope;
    float t_cross = 1.0e30;   /* the next envelope crossing */
#ifdef WITH_ENVELOPE
    float threshold = frame.envelope.w;
    bool has_field = threshold > 0.0 && !in_screen_envelope;
#endif
#ifdef WITH_SURFACE
    float surface_alpha = has_field ? frame.envelope_color.a : 0.0;
    float h = frame.field_march.x;
    /* with the surface drawn, crossings count from the box entry; without it, only where samples are */
    float t_cross_end = surface_alpha > 0.0 ? t_exit : t_visible_end;
    int m = 0;
    bool g = false;
    if (has_field) {
      m = surface_alpha > 0.0 ? 0 : max(0, int(floor((t_visible - t_enter) / h)));
      g = field_at(o_i + (t_enter + float(m) * h) * d_i) > threshold;
      inside = g;
      t_cross = next_crossing(m, g, t_enter, h, t_cross_end, o_i, d_i, inv_d, threshold);
    }
#endif
    int k = max(0, int(ceil((t_visible - t_enter) / step_len - jit - 1.0e-4)));
    int iteration = 0;
    bool done = false;
    int max_events = max_steps + int(frame.field_march.y) + 8;
    /* The march stops at each event (envelope crossing, transparent layer), handles it outside
     * the hot loop, and resumes; between events the region, so the style, is fixed. */
    for (int events = 0; events < max_events; events++) {
      float t_stop = min(t_visible_end, min(t_cross, t_layer));
      vec4 range = inside ? frame.inside_range : frame.outside_range;
      vec4 style = inside ? frame.inside_color : frame.outside_color;
      ivec3 current_cell = ivec3(-1);
      bool cell_empty = false;
#ifdef PER_SAMPLE_REGIONS
      int cell_region = OUTSIDE;
#endif
      for (; iteration < max_steps; iteration++) {
        float t = t_enter + (float(k) + jit) * step_len;
        if (t > t_stop) {
          break;
        }
        vec3 p = o_i + t * d_i;
        ivec3 cell = cell_of(p);
        if (cell != current_cell) {
          current_cell = cell;
          vec2 values = texelFetch(cells_tex, cell.zyx, 0).rg;
#ifdef PER_SAMPLE_REGIONS
          cell_region = OUTSIDE;
          if (has_field) {
            vec2 field_range = texelFetch(field_cells_tex, cell.zyx, 0).rg;
            cell_region = field_range.x > threshold ? INSIDE : (field_range.y <= threshold ? OUTSIDE : STRADDLE);
          }
          else if (in_screen_envelope) {
            cell_region = INSIDE;
          }
          bool sees_out = style_sees(frame.outside_range, values);
          bool sees_in = style_sees(frame.inside_range, values);
          cell_empty = cell_region == OUTSIDE ? !sees_out : cell_region == INSIDE ? !sees_in : (!sees_out && !sees_in);
#else
          cell_empty = !style_sees(range, values);
#endif
        }
        if (cell_empty) {
          /* every sample left in this cell (up to the event) is invisible: jump past them */
          float t_leave = min(cell_exit(cell, o_i, inv_d), t_stop);
          k = max(k + 1, int(ceil((t_leave - t_enter) / step_len - jit - 1.0e-4)));
          continue;
        }
        k++;
#ifdef PER_SAMPLE_REGIONS
        inside = cell_region == INSIDE || (cell_region == STRADDLE && field_at(p) > threshold);
        range = inside ? frame.inside_range : frame.outside_range;
        style = inside ? frame.inside_color : frame.outside_color;
#endif
        float v = sample_volume(p);
        if (v < range.x || v > range.y || range.z == 0.0) {
          continue;
        }
        float f = (v - range.x) * range.z;
        vec3 c = f * style.rgb;
        float a = 1.0 - pow(max(1.0 - style.a * f, 0.0), exponent);
        float delta = f > fmax ? f - fmax : 0.0;
        float beta = 1.0 - delta * (1.0 + min(range.w, 0.0));
        C = beta * C + (1.0 - beta * A) * a * c;
        A = beta * A + (1.0 - beta * A) * a;
        if (f > fmax) {
          fmax = f;
          mip_c = c;
          mip_gamma = max(range.w, 0.0);
        }
        if (depth == FAR_DEPTH && a > 0.0) {
          depth = -dot(frame.view_z_row, vec4(origin + t * dir, 1.0));
        }
        if (A >= OPAQUE_ENOUGH && (fmax >= 1.0 || stop_on_opacity)) {
          done = true;
          break;
        }
      }
      if (done) {
        break;
      }
#ifdef WITH_SURFACE
      if (t_cross < 1.0e29 && (t_cross <= t_layer || t_layer >= t_exit)) {
        if (surface_alpha > 0.0) {
          /* the envelope surface at t_cross, shaded with the field gradient as its normal */
          vec3 normal = normalize(transpose(mat3(frame.world_to_index)) * field_gradient(o_i + t_cross * d_i, threshold));
          float shade = 0.25 + 0.75 * abs(dot(normal, dir));
          vec3 c_s = frame.envelope_color.rgb * shade;
          C += (1.0 - A) * surface_alpha * c_s;
          A += (1.0 - A) * surface_alpha;
          if (depth == FAR_DEPTH) {
            depth = -dot(frame.view_z_row, vec4(origin + t_cross * dir, 1.0));
          }
        }
        inside = !inside;
        t_cross = next_crossing(m, g, t_enter, h, t_cross_end, o_i, d_i, inv_d, threshold);
        continue;
      }
#endif
      if (t_layer < t_exit) {
        /* blend the transparent mesh layer the march just reached, then march on behind it */
        vec4 lc = layer_color(layer, texel);
        C += (1.0 - A) * lc.rgb;
        A += (1.0 - A) * lc.a;
        if (depth == FAR_DEPTH && lc.a > 0.0) {
          depth = -dot(frame.view_z_row, vec4(origin + t_layer * dir, 1.0));
        }
        layer++;
        t_layer = layer < layers ? depth_to_t(layer_depth(layer, texel), ndc, origin, dir) : 1.0e30;
        continue;
      }
      break;
    }
  }
  /* gamma > 0: blend the MIP of the ray once, with the gamma of the region that set the maximum */
  C = mix(C, mip_c, mip_gamma);
  A = mix(A, fmax, mip_gamma);
  /* layers behind the volume (or all of them when the ray missed it) */
  for (; layer < layers; layer++) {
    vec4 lc = layer_color(layer, texel);
    float tl = depth_to_t(layer_depth(layer, texel), ndc, origin, dir);
    if (tl >= 1.0e29) {
      break;
    }
    C += (1.0 - A) * lc.rgb;
    A += (1.0 - A) * lc.a;
    if (depth == FAR_DEPTH && lc.a > 0.0) {
      depth = -dot(frame.view_z_row, vec4(origin + tl * dir, 1.0));
    }
  }
  vec4 result;
  if (composite_meshes && has_meshes) {
    /* nearest pass: the other volumes (clipped at the opaque meshes) lie in front of them */
    vec4 opaque = texelFetch(opaque_color, texel, 0);
    vec4 back = behind + (1.0 - behind.a) * opaque;
    result = vec4(C, A) + (1.0 - A) * back;
    if (depth == FAR_DEPTH && t_opaque < 1.0e29) {
      depth = -dot(frame.view_z_row, vec4(origin + t_opaque * dir, 1.0));
    }
  }
  else {
    result = vec4(C, A) + (1.0 - A) * behind;
  }

  if (frame.screen.w > 0.5 && frame.screen.x > 0.0) {
    /* the 2D envelope is drawn over the frame once, on the nearest volume's pass */
    bool draw = frame.screen_flags.x > 0.5 ? abs(screen_value) < screen_edge : in_screen_envelope;
    if (draw) {
      float alpha = frame.screen_color.a;
      result = vec4(frame.screen_color.rgb * alpha, alpha) + (1.0 - alpha) * result;
    }
  }
  out_color = result;
  out_depth = vec4(min(depth, behind_depth), 0.0, 0.0, 0.0);
}
