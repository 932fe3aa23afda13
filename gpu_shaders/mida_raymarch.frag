/* MIDA ray march of one volume, composited over the layers behind it (prev_*).
 * Equations: DESIGN.md "MIDA"; the numpy twin is reference/mida.py. */

#define FAR_DEPTH 1.0e10
#define OPAQUE_ENOUGH (1.0 - 1.0 / 1024.0)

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

bool style_sees(vec4 range, vec2 min_max)
{
  return range.z != 0.0 && min_max.y >= range.x && min_max.x <= range.y;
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

  vec3 o_i = (frame.world_to_index * vec4(origin, 1.0)).xyz;
  vec3 d_i = (frame.world_to_index * vec4(dir, 0.0)).xyz;
  vec3 inv_d = 1.0 / d_i;
  vec3 t_a = (-0.5 - o_i) * inv_d;
  vec3 t_b = (frame.dims.xyz - 0.5 - o_i) * inv_d;
  vec3 t_lo = min(t_a, t_b);
  vec3 t_hi = max(t_a, t_b);
  float t_enter = max(max(max(t_lo.x, t_lo.y), t_lo.z), 0.0);
  float t_exit = min(min(min(t_hi.x, t_hi.y), t_hi.z), seg_len);

  out_color = behind;
  out_depth = vec4(behind_depth, 0.0, 0.0, 0.0);
  if (!(t_enter < t_exit)) {
    return;
  }

  float step_len = frame.march.x;
  float exponent = frame.march.y;
  float jit = frame.march.z > 0.5 ? pixel_jitter(uvec2(full_px), uint(frame.march.w)) : 0.0;

  float low = frame.outside_range.x;
  float high = frame.outside_range.y;
  float inv_width = frame.outside_range.z;
  float gamma = frame.outside_range.w;
  vec3 base = frame.outside_color.rgb;
  float opacity = frame.outside_color.a;
  float beta_gain = 1.0 + min(gamma, 0.0);

  vec3 C = vec3(0.0);
  float A = 0.0;
  float fmax = 0.0;
  vec3 mip_c = vec3(0.0);
  float depth = FAR_DEPTH;
  int max_steps = int(frame.dims.w);
  /* Only pure DVR (gamma = -1, beta always 1) may stop on opacity alone. */
  bool stop_on_opacity = gamma <= -1.0;

  ivec3 current_cell = ivec3(-1);
  bool cell_empty = false;
  int k = 0;
  for (int iteration = 0; iteration < max_steps; iteration++) {
    float t = t_enter + (float(k) + jit) * step_len;
    if (t > t_exit) {
      break;
    }
    vec3 p = o_i + t * d_i;
    ivec3 cell = cell_of(p);
    if (cell != current_cell) {
      current_cell = cell;
      vec2 min_max = texelFetch(cells_tex, cell.zyx, 0).rg;
      cell_empty = !style_sees(frame.outside_range, min_max) && !style_sees(frame.inside_range, min_max);
    }
    if (cell_empty) {
      /* every sample left in this cell is invisible: jump to the first sample past it */
      float t_leave = cell_exit(cell, o_i, inv_d);
      k = max(k + 1, int(ceil((t_leave - t_enter) / step_len - jit - 1.0e-4)));
      continue;
    }
    k++;
    float v = sample_volume(p);
    if (v < low || v > high || inv_width == 0.0) {
      continue;
    }
    float f = (v - low) * inv_width;
    vec3 c = f * base;
    float a = 1.0 - pow(max(1.0 - opacity * f, 0.0), exponent);
    float delta = f > fmax ? f - fmax : 0.0;
    float beta = 1.0 - delta * beta_gain;
    C = beta * C + (1.0 - beta * A) * a * c;
    A = beta * A + (1.0 - beta * A) * a;
    if (f > fmax) {
      fmax = f;
      mip_c = c;
    }
    if (depth == FAR_DEPTH && a > 0.0) {
      depth = -dot(frame.view_z_row, vec4(origin + t * dir, 1.0));
    }
    if (A >= OPAQUE_ENOUGH && (fmax >= 1.0 || stop_on_opacity)) {
      break;
    }
  }
  if (gamma > 0.0) {
    C = mix(C, mip_c, gamma);
    A = mix(A, fmax, gamma);
  }
  vec4 mine = vec4(C, A);
  out_color = mine + (1.0 - A) * behind;
  out_depth = vec4(min(depth, behind_depth), 0.0, 0.0, 0.0);
}
