/* Scene meshes as the march sees them (engine/meshes.py): the opaque meshes end the ray, and up
 * to PEEL_LAYERS transparent layers, depth peeled, are blended where the ray passes them. */

#if PEEL_LAYERS != 3
#error "layer_color and layer_depth read three layers: add the samplers' cases"
#endif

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

struct Meshes {
  ivec2 texel;
  bool present;                  /* the scene has meshes (the mesh textures are valid) */
  bool composite;                /* this pass composites them (the nearest volume's) */
  float t_opaque;                /* the opaque hit, NO_HIT where none */
  int layers;                    /* transparent layers to blend on this pass */
  int next;                      /* the next one to blend */
  float t_next;                  /* its ray parameter, NO_HIT when none */
};

/* The meshes on this pixel's ray; the opaque ones clip the ray. Without WITH_MESHES (a scene with
 * no meshes) none: their lookups are compiled out, as llvmpipe would run them for every pixel. */
Meshes meshes_on_ray(ivec2 texel, inout Ray r)
{
  Meshes m;
  m.texel = texel;
  m.composite = frame.meshes.y > 0.5;
  m.next = 0;
#ifdef WITH_MESHES
  m.present = frame.meshes.w > 0.5;
  m.t_opaque = m.present ? depth_to_t(texelFetch(opaque_depth, texel, 0).r, r) : NO_HIT;
  r.t_exit = min(r.t_exit, m.t_opaque);
  m.layers = m.composite ? int(frame.meshes.x) : 0;
  m.t_next = m.layers > 0 ? depth_to_t(layer_depth(0, texel), r) : NO_HIT;
#else
  m.present = false;
  m.t_opaque = NO_HIT;
  m.layers = 0;
  m.t_next = NO_HIT;
#endif
  return m;
}

/* Blend the transparent layer the march has reached, and move to the one behind it. */
void blend_next_layer(inout Composite acc, inout Meshes m, Ray r)
{
  blend_under(acc, layer_color(m.next, m.texel), r, m.t_next);
  m.next++;
  m.t_next = m.next < m.layers ? depth_to_t(layer_depth(m.next, m.texel), r) : NO_HIT;
}

/* The layers behind the volume (all of them when the ray missed it). */
void blend_layers_behind(inout Composite acc, inout Meshes m, Ray r)
{
  for (; m.next < m.layers; m.next++) {
    vec4 lc = layer_color(m.next, m.texel);
    float tl = depth_to_t(layer_depth(m.next, m.texel), r);
    if (!is_hit(tl)) {
      break;
    }
    blend_under(acc, lc, r, tl);
  }
}

/* The ray's colour over what lies behind it: the passes behind (prev_color) and, on the nearest
 * pass, the opaque meshes, which lie behind every volume they clipped, and under everything the
 * world colour, which opaque meshes and holdouts (colour 0, alpha 0, yet opaque) hide. */
vec4 over_behind(inout Composite acc, Meshes m, Ray r)
{
  vec4 behind = texelFetch(prev_color, m.texel, 0);
  bool covered = false;
  if (m.composite && m.present) {
    behind += (1.0 - behind.a) * texelFetch(opaque_color, m.texel, 0);
    covered = is_hit(m.t_opaque);
    if (acc.depth == FAR_DEPTH && covered) {
      acc.depth = view_depth(r, m.t_opaque);
    }
  }
  vec4 result = vec4(acc.C, acc.A) + (1.0 - acc.A) * behind;
  if (m.composite && !covered) {
    result += (1.0 - result.a) * frame.background;
  }
  return result;
}
