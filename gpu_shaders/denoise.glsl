/* The denoising data (engine/passes.py: Denoising Albedo, Denoising Normal), compiled in with
 * WITH_DENOISE_DATA alone: a final render whose denoising passes are on draws this variant of the
 * march, which writes out_albedo and out_normal besides the colour and depth it writes as every
 * variant does (the same code: those stay what the frame without them is).
 * Albedo: the frame's colour with a path-traced camera path's radiance replaced by the albedo of
 * its first collision (region_albedo: the Monte Carlo mode's <mode>_albedo), and the passes behind's
 * albedo for their colour; the other modes' samples, the meshes and the world count with their own
 * colour. Normal: the world normal, facing the camera, of the first visible sample (or the first
 * collision), times the pass's coverage, over the passes behind's. */
#ifdef WITH_DENOISE_DATA
float denoise_first_t = NO_HIT;     /* the march's first sample that adds opacity: ray parameter, */
vec3 denoise_first_p = vec3(0.0);   /* index position */

void denoise_note_sample(float t, vec3 p)
{
  if (!is_hit(denoise_first_t)) {
    denoise_first_t = t;
    denoise_first_p = p;
  }
}

/* The unit world normal of the gradient at index position p, facing the camera (zero where flat). */
vec3 denoise_normal_at(vec3 p, Ray ray)
{
  vec3 n = world_normal(index_gradient(p));
  return dot(n, ray.dir) > 0.0 ? -n : n;
}

/* front: the composite before the finishes (what lies in front of a path's collision); own: after
 * them; covered: its opacity once the mesh layers behind are blended; result: the colour written,
 * before the 2D envelope's tint; t_traced: the path's first collision (NO_HIT: none). */
void denoise_outputs(Composite front, vec4 own, float covered, vec4 result, Ray ray, float t_traced,
                     ivec2 texel, ScreenEnvelope screen)
{
  vec4 albedo = own;
  bool met = is_hit(denoise_first_t);
  vec3 p = denoise_first_p;
  if (is_hit(t_traced) && own.a > 0.0) {
    vec3 hit = ray.o_i + t_traced * ray.d_i;
    bool inside = region_inside_at(hit, ray.origin + t_traced * ray.dir);
    vec3 a = region_albedo(inside, region_style(inside), sample_volume(hit));
    albedo = vec4(front.C + (1.0 - front.A) * a, own.a);
    p = met ? p : hit;
    met = true;
  }
  vec3 n = met ? denoise_normal_at(p, ray) : vec3(0.0);
  /* the colour's terms are linear in what lies behind: swap the passes behind's colour for their albedo */
  vec4 behind = texelFetch(prev_albedo, texel, 0) - texelFetch(prev_color, texel, 0);
  out_albedo = screen_overlay(result + (albedo - own) + (1.0 - covered) * behind, screen);
  out_normal = vec4(own.a * n + (1.0 - own.a) * texelFetch(prev_normal, texel, 0).xyz, 0.0);
}
#endif
