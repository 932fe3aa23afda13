/* Label colours: the volume's label map drawn in its labels' colours and opacities, a surface where
 * the ray enters a shown label, with smooth boundaries (the labels' indicators interpolated, not
 * their numbers: labels_pick), shaded by the gradient of the label's indicator. The numpy twin is
 * reference/modes/labels.py (and reference/labels.py); the style is packed by modes/labels.py:
 *   range = (the gap in steps after which a label is entered afresh, the normal's reach in voxels, 0, 0)
 *   lighting, shading: its shading capability's (march_common.glsl light_sample)
 * WITH_LABEL_COLOURS (its feature) binds the map: label_numbers_tex, LABEL_NUMBERS label numbers a
 * texel along k (volume/label_bits.py pack_numbers), and label_colours_tex, LABEL_COUNT + 1 texels of
 * colour and opacity by number (opacity 0: hidden). The frame's macro cells for it are those near a
 * shown label (engine/frame.py label_cells), so it sees every cell the march visits. */

/* The ray's last sample of the mode, acc.labels: its label (0 none) and ray parameter. A sample more
 * than range.x steps after it follows a gap (skipped cells, the other region): its label is entered
 * afresh, as at a cut.
 * LABELS_OPAQUE (engine/frame.py labels_deferred: the labels are the inside region, every shown label
 * is opaque and the region's mask is exactly their voxels) defers the surface to the finish, as the
 * isosurface does its hit: the ray's first inside sample is then a shown label's entry, which ends
 * the ray, so the loop keeps that sample alone (Mode.defers_colour: deferred_w its weight in C) and
 * the label's pick and shading run once per ray. Run in the loop, llvmpipe ran them, masked, for
 * each pixel of its 8 that entered a label: 3.2x a plain DVR frame against 1.2x (docs/benchmarks.md). */
struct LabelsState {
  float last;
  float last_t;
  float deferred_w;              /* LABELS_OPAQUE: (1 - A) at the entry, 0 until one */
#ifdef LABELS_OPAQUE
  vec3 p;                        /* the entry's sample: index position, step, ray parameter and ray */
  vec3 dp;
  float t;
  vec3 origin;
  vec3 dir;
#endif
};

LabelsState labels_init()
{
#ifdef LABELS_OPAQUE
  return LabelsState(0.0, -1.0e30, 0.0, vec3(0.0), vec3(0.0), 0.0, vec3(0.0), vec3(0.0));
#else
  return LabelsState(0.0, -1.0e30, 0.0);
#endif
}

bool labels_sees(Style s, vec2 min_max)
{
  return true;
}

bool labels_visible(Style s, float v)
{
  return true;
}

/* The label numbers of a cell's 8 corners (march_common.glsl voxel_cell, corner c = 4 di + 2 dj + dk):
 * one texel a column of two k corners where they share it (the map holds LABEL_NUMBERS along k). */
void corner_numbers(ivec3 lo, ivec3 hi, out int held[8])
{
  int t_lo = lo.z / LABEL_NUMBERS;
  int t_hi = hi.z / LABEL_NUMBERS;
  uint s_lo = uint(8 * (lo.z % LABEL_NUMBERS));
  uint s_hi = uint(8 * (hi.z % LABEL_NUMBERS));
  for (int column = 0; column < 4; column++) {
    ivec3 v = corner_voxel(lo, hi, 2 * column);
    uint low = uint(texelFetch(label_numbers_tex, ivec3(t_lo, v.y, v.x), 0).r);
    uint high = t_hi == t_lo ? low : uint(texelFetch(label_numbers_tex, ivec3(t_hi, v.y, v.x), 0).r);
    held[2 * column] = int((low >> s_lo) & 255u);
    held[2 * column + 1] = int((high >> s_hi) & 255u);
  }
}

vec4 label_colour(int number)
{
  return texelFetch(label_colours_tex, ivec2(number, 0), 0);
}

/* Whether a label number is drawn (shown, opacity above 0; 0 none): from the block, where the colour
 * table's fetch at each of a pick's 8 corners made translucent labels' frames 1.25x as long. */
bool label_shown(int number)
{
  return frame.label_shown[number >> 2][number & 3] > 0.5;
}

/* The label drawn at p: of the corners' shown labels, the one of the largest weight (the sum of the
 * trilinear weights of the corners holding it; the first corner's among equals), where their total
 * (the union's indicator) exceeds 0.5; 0 elsewhere. */
int labels_pick(vec3 p)
{
  ivec3 lo, hi;
  vec3 f;
  voxel_cell(p, lo, hi, f);
  int held[8];
  corner_numbers(lo, hi, held);
  float w[8];
  float total = 0.0;
  for (int c = 0; c < 8; c++) {
    w[c] = label_shown(held[c]) ? corner_weight(f, c) : 0.0;
    total += w[c];
  }
  if (total <= 0.5) {
    return 0;
  }
  int best = 0;
  float best_w = 0.0;
  for (int c = 0; c < NOT_UNROLLED(8); c++) {
    float lw = 0.0;
    for (int d = 0; d < 8; d++) {
      lw += held[d] == held[c] ? w[d] : 0.0;
    }
    if (lw > best_w) {     /* a hidden label's corners, and no label's, weigh 0 */
      best = held[c];
      best_w = lw;
    }
  }
  return best;
}

/* The interpolated indicator of one label at p. */
float label_indicator(vec3 p, int number)
{
  ivec3 lo, hi;
  vec3 f;
  voxel_cell(p, lo, hi, f);
  int held[8];
  corner_numbers(lo, hi, held);
  float sum = 0.0;
  for (int c = 0; c < 8; c++) {
    sum += held[c] == number ? corner_weight(f, c) : 0.0;
  }
  return sum;
}

/* Its central differences `reach` voxels either side, index space: the normal of the label's surface
 * (one voxel shows the mask's facets, two smooth them: modes/labels.py GRADIENT_REACH). */
vec3 label_gradient(vec3 p, int number, float reach)
{
  vec3 g = vec3(0.0);
  for (int i = 0; i < NOT_UNROLLED(6); i++) {     /* +x, -x, +y, -y, +z, -z */
    vec3 axis = vec3(equal(ivec3(i / 2), ivec3(0, 1, 2)));
    float side = i % 2 == 0 ? 1.0 : -1.0;
    g += axis * (side * label_indicator(p + side * reach * axis, number));
  }
  return g;
}

/* The colour of a label's surface where the ray enters it at sample x: shaded where the style shades,
 * by the label's gradient on its boundary (facing the viewer where that vanishes, as on a cut through
 * the label). */
vec3 labels_surface(Style s, int label, Sample x)
{
  vec3 c = label_colour(label).rgb;
  if (s.lighting.x > 0.5) {
    /* shaded on the boundary itself, found by bisection towards the sample before (as the isosurface's
     * hit): the gradient at the sample, up to a step inside, would vary from ray to ray (speckle) */
    float back = -1.0;
    float ahead = 0.0;
    for (int i = 0; i < NOT_UNROLLED(BISECTION_STEPS); i++) {
      float mid = 0.5 * (back + ahead);
      if (labels_pick(x.p + mid * x.dp) == label) {
        ahead = mid;
      }
      else {
        back = mid;
      }
    }
    float hit = 0.5 * (back + ahead);
    vec3 n = world_normal(label_gradient(x.p + hit * x.dp, label, s.range.y));
    c = light_sample(s, c, n == vec3(0.0) ? -x.dir : n, x.origin + (x.t + hit * x.step) * x.dir, x.dir);
  }
  return c;
}

#ifdef LABELS_OPAQUE
/* The first inside sample: an opaque label's entry (an outside sample lies in no shown label). */
float labels_accumulate(inout Composite acc, Style s, float v, Sample x)
{
  if (s.lut_row == 0 || acc.labels.deferred_w > 0.0) {
    return 0.0;
  }
  acc.labels.deferred_w = 1.0 - acc.A;
  acc.labels.p = x.p;
  acc.labels.dp = x.dp;
  acc.labels.t = x.t;
  acc.labels.origin = x.origin;
  acc.labels.dir = x.dir;
  acc.A += 1.0 - acc.A;      /* composite_sample's (1 - A) 1, to the bit */
  return 1.0;
}

/* The entry's label, picked and shaded once, added to C as if at the entry. */
void labels_finish(inout Composite acc)
{
  if (acc.labels.deferred_w > 0.0) {
    Sample x = Sample(acc.labels.p, acc.labels.dp, acc.labels.t, frame.march.x, frame.march.y, acc.labels.origin,
                      acc.labels.dir);
    acc.C += acc.labels.deferred_w * labels_surface(region_style(true), labels_pick(x.p), x);
  }
}
#else
/* A label's surface where the ray enters it (from nothing, another label or a gap), of its colour and
 * opacity. */
float labels_accumulate(inout Composite acc, Style s, float v, Sample x)
{
  int label = labels_pick(x.p);
  float number = float(label);
  bool entering = label > 0 && (acc.labels.last != number || x.t > acc.labels.last_t + s.range.x * x.step);
  acc.labels.last = number;
  acc.labels.last_t = x.t;
  if (!entering) {
    return 0.0;
  }
  float a = label_colour(label).a;
  composite_sample(acc, labels_surface(s, label, x), a);
  return a;
}

void labels_finish(inout Composite acc)
{
}
#endif

/* The rest of a cell adds nothing where every voxel its samples read holds the label the ray is in
 * (label_uniform_tex, segmentation/label_map.py uniform_cells) and its sample at t follows the last
 * without a gap: each sample there would pick that label and not enter it. The march then skips the
 * cell and labels_skipped notes its last sample, as the samples would have. (LABELS_OPAQUE: the first
 * entry ends the ray; nothing to skip.) */
bool labels_idle(Composite acc, Style s, ivec3 cell, float t, float step_len)
{
#ifdef LABELS_OPAQUE
  return false;
#else
  float held = texelFetch(label_uniform_tex, cell.zyx, 0).r;
  return held > 0.0 && acc.labels.last == held && t <= acc.labels.last_t + s.range.x * step_len;
#endif
}

void labels_skipped(inout Composite acc, float t)
{
  acc.labels.last_t = max(acc.labels.last_t, t);
}

bool labels_stops_on_opacity(Style s)
{
  return true;
}
