/* Ray march of one volume, composited over the passes behind it (prev_*).
 * gpu_shaders.raymarch_source puts it together, in this order: march_common.glsl (ray, sampling,
 * cells, depth, the Composite with the state of the pass's modes), the modes of the two regions
 * (modes/<mode>.glsl), the region dispatch it writes for them (region_sees, region_visible,
 * region_accumulate, regions_settled, regions_finish, ...), envelope.glsl,
 * labels.glsl, layers.glsl and denoise.glsl, then this file. Its defines pick the variant: WITH_ENVELOPE compiles the 3D
 * envelope in, WITH_SURFACE its surface as well (llvmpipe pays for code in the loop even where
 * it is skipped), WITH_LABELS the labels as the inside region instead of the 3D envelope
 * (labels.glsl), WITH_SCREEN the 2D envelope (strokes), WITH_MESHES the scene's mesh layers,
 * WITH_SLICES the volume's slice planes (slices.glsl),
 * OUTSIDE_MODE and INSIDE_MODE the regions' modes; WITH_DENOISE_DATA the denoising passes' outputs
 * (denoise.glsl); NO_MARCH leaves the march out (for the pixels
 * whose rays miss what the pass draws: there the march would blend only the mesh layers, which
 * blend_layers_behind blends alike).
 * Samples are classified inside or outside the envelopes and drawn with that region's style and
 * mode; the Composite (the colour, each mode's state) carries across regions.
 * The numpy twin is reference/mida.py. */

/* The march: samples on the grid t_enter + (k + jitter) step, clipped to the box of the cells some
 * style sees, skipping the cells the region's style cannot see. It stops at each event (envelope
 * crossing, transparent layer), handles it outside the hot loop, and resumes; between events the
 * region, so the style, is fixed. */
#if defined(WITH_SURFACE) || defined(WITH_MESHES) || defined(WITH_SLICES)
#define MARCH_EVENTS     /* the march stops at envelope crossings, mesh layers or slices and resumes */
#endif

#if defined(CUTTER_EVENTS) && !defined(MARCH_EVENTS)
#define MARCH_EVENTS     /* and at the cutters' (cutters.glsl): holes, the INSIDE cutters' ends */
#endif

void march(inout Composite acc, Ray ray, inout Meshes meshes, bool in_screen_envelope, vec2 full_px)
{
#ifdef WITH_SLICES
  vec2 sliced = slices_cut(vec2(-NO_HIT, NO_HIT), ray);     /* what the cutting slices leave of the ray */
#else
  vec2 sliced = vec2(-NO_HIT, NO_HIT);
#endif
#ifdef WITH_CUTTERS
  vec2 visible = cut_ray_begin(ray, sliced);    /* with caps the ray ends on the cap it meets (drawn below) */
#else
  vec2 visible = visible_interval(ray);
  visible = vec2(max(visible.x, sliced.x), min(visible.y, sliced.y));
#endif
  float step_len = frame.march.x;
  float exponent = frame.march.y;
  float jit = frame.march.z > 0.5 ? pixel_jitter(uvec2(full_px), uint(frame.march.w)) : 0.0;
  int max_steps = int(frame.dims.w);
  /* whether each region's mode may stop the ray on opacity alone: uniform, asked once */
  bool outside_stops = region_stops_on_opacity(false, region_style(false));
  bool inside_stops = region_stops_on_opacity(true, region_style(true));
  bool stop_on_opacity = outside_stops && inside_stops;

  bool inside = in_screen_envelope;
  float t_cross = NO_HIT;   /* the next envelope crossing */
#ifdef WITH_SLICES
  Slices slices = slices_on_ray(ray);     /* slices.glsl: the slice planes this ray meets */
#endif
#ifdef WITH_ENVELOPE
  Envelope env;
  t_cross = envelope_begin(env, ray, in_screen_envelope, visible, inside);
#endif
#ifdef CUTTER_EVENTS
  Cuts cut;
  cuts_begin(cut, visible);         /* visible.x moves past the holes the ray starts in */
  bool base_inside = inside;        /* the envelopes' region, which the INSIDE cutters reshape */
#endif
#ifdef CUTTER_CAPS
  visible = cut_before_cap(visible);
#endif
  int k = max(0, int(ceil((visible.x - ray.t_enter) / step_len - jit - 1.0e-4)));
  int iteration = 0;
#ifdef MARCH_EVENTS
  int max_events = max_steps + int(frame.field_march.y) + 8;
#ifdef CUTTER_EVENTS
  max_events += 2 * MAX_CUTTERS;    /* a hole's start, an INSIDE cutter's ends */
#endif
  for (int events = 0; events < max_events; events++) {
#else
  {     /* no events: the march runs once (a loop around it cost llvmpipe 3-4% of the frame) */
#endif
    float t_stop = min(visible.y, min(t_cross, meshes.t_next));
#ifdef WITH_SLICES
    t_stop = min(t_stop, slices.t_next);
#endif
#ifdef CUTTER_EVENTS
    t_stop = min(t_stop, cut.t_next);
    inside = cut_combine(base_inside, cut.force);
#endif
    Style style = region_style(inside);
    ivec3 current_cell = ivec3(-1);
    bool cell_empty = false;
    int cell_reach = 0;     /* no style sees a cell within this many cells of it (macro.empty_reach) */
#if defined(PER_SAMPLE_REGIONS) || defined(WITH_LABELS)
    int region = OUTSIDE;
#endif
#ifdef REGIONS_IDLE
    bool cell_idle = false;     /* the cell's region's mode says its samples would add nothing */
    bool cell_inside = false;
#endif
    for (; iteration < max_steps; iteration++) {
      /* the next sample in a cell some style can see: the cells it cannot see are skipped in a
       * loop of their own, so that a ray skipping them does not hold up the others' samples
       * (llvmpipe runs a loop's body for its 8 pixels while any of them needs it) */
      float t;
      vec3 p;
      bool found = false;
      for (; iteration < max_steps; iteration++) {
        t = ray.t_enter + (float(k) + jit) * step_len;
        if (t > t_stop) {
          break;
        }
        p = ray.o_i + t * ray.d_i;
        ivec3 cell = cell_of(p);
        if (cell != current_cell) {
          current_cell = cell;
          vec2 values = texelFetch(cells_tex, cell.zyx, 0).rg;
          cell_reach = cell_reach_of(values);
#if defined(WITH_LABELS) || defined(PER_SAMPLE_REGIONS)
#if defined(WITH_LABELS)
          region = label_cell_region(cell, in_screen_envelope);
#else
          region = cell_region(env, cell, in_screen_envelope);
#endif
#ifdef CUTTER_EVENTS
          region = cut.force < 0 ? region : cut.force;
#endif
          cell_empty = !cell_sees(region, values);
#else
          cell_empty = !region_sees(inside, style, values);
#endif
#ifdef REGIONS_IDLE
          /* a cell of one region whose mode says, at its first sample, that its samples would add
           * nothing (the labels inside the label the ray is in): skipped like an empty one */
#if defined(WITH_LABELS) || defined(PER_SAMPLE_REGIONS)
          cell_inside = region == INSIDE;
          cell_idle = !cell_empty && region != STRADDLE &&
                      region_idle(cell_inside, acc, region_style(cell_inside), cell, t, step_len);
#else
          cell_inside = inside;
          cell_idle = !cell_empty && region_idle(inside, acc, style, cell, t, step_len);
#endif
#endif
        }
#ifdef REGIONS_IDLE
        if (!cell_empty && !cell_idle) {
#else
        if (!cell_empty) {
#endif
          found = true;
          break;
        }
        /* every sample left in this cell (up to the event) is invisible, and so is every sample
         * in the block of cells within its reach, which no style sees: jump past them */
        float t_leave = min(block_exit(cell, cell_reach, ray), t_stop);
        int k_next = max(k + 1, int(ceil((t_leave - ray.t_enter) / step_len - jit - 1.0e-4)));
#ifdef REGIONS_IDLE
        if (cell_idle) {        /* the mode told the last sample it skipped */
          region_skipped(cell_inside, acc, ray.t_enter + (float(k_next - 1) + jit) * step_len);
        }
#endif
        k = k_next;
      }
      if (!found) {
        break;
      }
      k++;
#if defined(WITH_LABELS)
      inside = label_sample_inside(region, p);
      style = region_style(inside);
#elif defined(PER_SAMPLE_REGIONS)
      inside = sample_inside(env, region, p);
      style = region_style(inside);
#endif
      float v = sample_volume(p);
      if (!region_visible(inside, style, v)) {
        continue;
      }
      Sample x = Sample(p, step_len * ray.d_i, t, step_len, exponent, ray.origin, ray.dir);
      float a = region_accumulate(inside, acc, style, v, x);
      if (acc.depth == FAR_DEPTH && a > 0.0) {
        acc.depth = view_depth(ray, t);
      }
#ifdef WITH_DENOISE_DATA
      if (a > 0.0) {
        denoise_note_sample(t, p);
      }
#endif
      if (acc.A >= OPAQUE_ENOUGH && regions_settled(acc, stop_on_opacity, outside_stops, inside_stops)) {
        return;     /* nothing behind can change the pixel, not even the events */
      }
    }
#ifdef CUTTER_EVENTS
    /* a cutter's event before the next crossing, layer and slice (it goes first where they meet it at one t) */
    bool cut_first = is_hit(cut.t_next) && cut.t_next <= t_cross && cut.t_next <= meshes.t_next;
#ifdef WITH_SLICES
    cut_first = cut_first && cut.t_next <= slices.t_next;
#endif
    if (cut_first) {
      cut_event(cut, ray, k, jit, step_len);
      continue;
    }
#endif
#ifdef WITH_SLICES
    /* a slice before the next crossing and layer (they go first where they meet it at one t) */
    if (is_hit(slices.t_next) && slices.t_next < t_cross && slices.t_next < meshes.t_next) {
      if (blend_next_slice(acc, slices, ray)) {
        return;     /* an opaque slice: nothing behind it shows */
      }
      continue;
    }
#endif
#ifdef WITH_SURFACE
    if (is_hit(t_cross) && (t_cross <= meshes.t_next || meshes.t_next >= ray.t_exit)) {
      /* none where a cutter or a cutting slice hides the volume (ray_kept holds the slices' cut) */
#if defined(WITH_CUTTERS)
      if (env.surface_alpha > 0.0 && ray_keeps(t_cross)) {
#elif defined(WITH_SLICES)
      if (env.surface_alpha > 0.0 && t_cross >= sliced.x && t_cross <= sliced.y) {
#else
      if (env.surface_alpha > 0.0) {
#endif
        draw_surface(acc, env, ray, t_cross);
      }
      inside = !inside;
#ifdef CUTTER_EVENTS
      base_inside = !base_inside;
#endif
      t_cross = next_crossing(env, ray);
      continue;
    }
#endif
#ifdef WITH_MESHES
    if (meshes.t_next < ray.t_exit) {
      blend_next_layer(acc, meshes, ray);   /* then march on behind it */
      continue;
    }
#endif
#ifdef MARCH_EVENTS
    break;
#endif
  }
#ifdef CUTTER_CAPS
  draw_end_cap(acc, ray);   /* where the march reached it (an opaque sample, slice or layer returns) */
#endif
}

/* The region of any point, as the march decides it along a camera ray: inside the 2D envelope (the
 * point projected into the scene camera's frame), the shown labels or the 3D envelope's field. */
bool region_inside_at(vec3 p, vec3 world)
{
  bool inside = false;
#ifdef WITH_SCREEN
  if (frame.screen.x > 0.0) {
    vec4 cam = frame.world_to_camera * vec4(world, 1.0);
    inside = cam.w > 0.0 && screen_field(cam.xy / cam.w * 0.5 + 0.5) > frame.screen.y;
  }
#endif
#if defined(WITH_LABELS)
  inside = inside || label_at(p);
#elif defined(WITH_ENVELOPE)
  inside = inside || (frame.envelope.w > 0.0 && field_at(p) > frame.envelope.w);
#endif
#ifdef WITH_CUTTERS
  inside = cut_combine(inside, cut_force_at(world));    /* as the INSIDE cutters reshape it */
#endif
  return inside;
}

void main()
{
  vec2 full_px = gl_FragCoord.xy + frame.pixels.xy;
  Ray ray = pixel_ray(full_px);
  ScreenEnvelope screen = screen_envelope(ray);          /* in uniform control flow */
  Meshes meshes = meshes_on_ray(ivec2(gl_FragCoord.xy), ray);
  Composite acc = composite_empty();
  float t_traced = NO_HIT;
#ifndef NO_MARCH    /* the variant for the pixels whose rays meet nothing the pass draws (FrameRenderer.draw) */
  if (ray.t_enter < ray.t_exit) {
    /* a mode that traces the ray (the path tracer) goes first; the march stops where it says: the
     * other region's samples in front of its medium's first collision are composited over it */
    t_traced = regions_trace(acc, ray, full_px);
    ray.t_exit = min(ray.t_exit, t_traced);
    march(acc, ray, meshes, screen.inside, full_px);
  }
#endif
#ifdef WITH_DENOISE_DATA
  Composite front = acc;
#endif
  regions_finish(acc);
#ifdef WITH_DENOISE_DATA
  vec4 own = vec4(acc.C, acc.A);
#endif
  blend_layers_behind(acc, meshes, ray);
  vec4 result = over_behind(acc, meshes, ray);
  out_color = screen_overlay(result, screen);
  out_depth = vec4(min(acc.depth, texelFetch(prev_depth, meshes.texel, 0).r), 0.0, 0.0, 0.0);
#ifdef WITH_DENOISE_DATA
  denoise_outputs(front, own, acc.A, result, ray, t_traced, meshes.texel, screen);
#endif
}
