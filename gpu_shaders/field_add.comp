/* Adds a batch of metaball elements to the baked field (engine/envelope_gpu.py packs the inputs).
 *
 * One invocation per field texel column (k, j) and chunk of CHUNK texels along i, in TILE x TILE x 1
 * work groups. A group reads the list of the elements whose texel boxes reach its tile and chunk
 * (tile_tex: first entry and count in list_tex; entries in element order), so a texel only
 * evaluates the elements that can reach it. Their terms are summed in element order in a private
 * array, then added to the field with one image load and store per texel (a store alone where
 * `chunks.w` is 1: the first dispatch of a full rebake, on a cleared field).
 *
 * A list entry is ENTRY_TEXELS RGBA32F texels, in element space scaled by 1 / radius (the term is
 * s (1 - |q|^2)^3; ellipsoids have their axis scaling folded in), around the texel c in the middle
 * of the element's texel box (keeps |q| small, so float32 round-off stays ~1e-7):
 *   0: dq/di, signed strength   1: dq/dj, c.i   2: dq/dk, c.j   3: q at c, c.k
 *   FLATTEN only: 4: box lo j, hi j, lo k, hi k   5: flattening f along local x, y, z
 * Compiled twice: for balls and ellipsoids (along a column |q|^2 is a quadratic in i), and with
 * FLATTEN for capsules, planes and cubes (q' = sign(q) max(|q| - f, 0), Blender's shaping):
 * llvmpipe pays for the code of a loop even where no element runs it, hence two shaders.
 * Per column the i range is trimmed to where the term can be nonzero (the unit sphere over the
 * axes that are not flattened; FLATTEN also the slab |q| < f + 1 on each axis), with a margin for
 * round-off. The host keeps an invocation's loop iterations under llvmpipe's cap of
 * 65535 (envelope_gpu.LOOP_BUDGET). */

vec4 entry_texel(int slot, int texel)
{
  return texelFetch(list_tex, ivec2((slot % LIST_WIDTH) * ENTRY_TEXELS + texel, slot / LIST_WIDTH), 0);
}

void main()
{
  ivec2 tile = ivec2(gl_WorkGroupID.xy) + span.xy;
  ivec2 kj = tile * TILE + ivec2(gl_LocalInvocationID.xy);   /* field texel (k, j) */
  if (kj.x > span.z || kj.y > span.w) {
    return;
  }
  int chunk = int(gl_WorkGroupID.z) + chunks.x;
  int chunk_lo = chunk * CHUNK;
  float last = float(min(CHUNK, chunks.z - chunk_lo) - 1);   /* in the chunk */
  vec2 range = texelFetch(tile_tex, ivec2(tile.x, tile.y + chunk * chunks.y), 0).rg;
  int first = int(range.x);
  int count = int(range.y);
  float acc[CHUNK];
  for (int i = 0; i < CHUNK; i++) {
    acc[i] = 0.0;
  }
  int used_lo = CHUNK, used_hi = -1;
  for (int e = 0; e < count; e++) {
    int slot = first + e;
#ifdef FLATTEN
    vec4 box = entry_texel(slot, 4);
    if (float(kj.y) < box.x || float(kj.y) > box.y || float(kj.x) < box.z || float(kj.x) > box.w) {
      continue;
    }
#endif
    vec4 di = entry_texel(slot, 0);
    vec4 dj = entry_texel(slot, 1);
    vec4 dk = entry_texel(slot, 2);
    vec4 qc = entry_texel(slot, 3);
    float strength = di.w;
    float ci = dj.w - float(chunk_lo);                  /* the centre texel's i, in the chunk */
    vec3 dq = di.xyz;
    vec3 q0 = dj.xyz * (float(kj.y) - dk.w) + dk.xyz * (float(kj.x) - qc.w) + qc.xyz;   /* at i = ci */
#ifdef FLATTEN
    vec3 flatten = entry_texel(slot, 5).xyz;
    vec3 keep = vec3(equal(flatten, vec3(0.0)));
    vec3 qw = q0 * keep, dw = dq * keep;
#else
    vec3 qw = q0, dw = dq;
#endif
    /* the unit sphere over the axes that are not flattened: |qw + (i - ci) dw|^2 < 1 */
    float a = dot(dw, dw);
    float lo = 0.0, hi = last;
    float centre = 0.0, rest = 0.0;
#ifdef FLATTEN
    if (a > 1.0e-6 * dot(dq, dq)) {
#endif
      float t = -dot(qw, dw) / a;                       /* closest approach, i - ci */
      vec3 closest = qw + t * dw;
      rest = 1.0 - dot(closest, closest);               /* 1 - the smallest |qw|^2 */
      if (rest < -1.0e-5) {
        continue;
      }
      float half_w = sqrt(max(rest, 0.0) / a);
      centre = ci + t;
      lo = max(lo, centre - half_w);
      hi = min(hi, centre + half_w);
#ifdef FLATTEN
    }
    /* the slabs |q| < f + 1 on each axis */
    vec3 adq = max(abs(dq), vec3(1.0e-20));
    vec3 mid = ci - q0 * sign(dq) / adq;
    vec3 reach = (flatten + 1.0) / adq;
    lo = max(lo, max(max(mid.x - reach.x, mid.y - reach.y), mid.z - reach.z));
    hi = min(hi, min(min(mid.x + reach.x, mid.y + reach.y), mid.z + reach.z));
#endif
#ifdef FLATTEN
    const float margin = 1.0;
#else
    const float margin = 0.01;      /* the chord is exact to 1e-4 texel, but where |q| ~ 1 (term ~ 0) */
#endif
    int i0 = max(int(ceil(clamp(lo, -2.0, last + 2.0) - margin)), 0);
    int i1 = min(int(floor(clamp(hi, -2.0, last + 2.0) + margin)), int(last));
    if (i0 > i1) {
      continue;
    }
    used_lo = min(used_lo, i0);
    used_hi = max(used_hi, i1);
#ifdef FLATTEN
    for (int i = i0; i <= i1; i++) {
      vec3 q = q0 + (float(i) - ci) * dq;
      q = sign(q) * max(abs(q) - flatten, 0.0);
      float d = 1.0 - dot(q, q);
      acc[i] += d > 0.0 ? strength * d * d * d : 0.0;
    }
#else
    /* d = 1 - |q|^2 = rest - a (i - centre)^2 */
    for (int i = i0; i <= i1; i++) {
      float u = float(i) - centre;
      float d = rest - a * u * u;
      acc[i] += d > 0.0 ? strength * d * d * d : 0.0;
    }
#endif
  }
  if (chunks.w == 1) {
    for (int i = used_lo; i <= used_hi; i++) {
      imageStore(field_img, ivec3(kj, chunk_lo + i), vec4(acc[i]));
    }
  }
  else {
    for (int i = used_lo; i <= used_hi; i++) {
      ivec3 at = ivec3(kj, chunk_lo + i);
      imageStore(field_img, at, vec4(imageLoad(field_img, at).r + acc[i]));
    }
  }
}
