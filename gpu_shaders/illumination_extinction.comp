/* The illumination volume's medium (engine/illumination.py; twin reference/illumination.py
 * extinction_volume): at each texel centre of the illumination grid, the extinction per world unit of
 * the sample there under its own region's style (the inside region where the 3D envelope's field
 * exceeds its threshold, WITH_ENVELOPE, or the shown labels hold it, WITH_LABELS), and the region.
 * The style's extinction is its table (modes.extinction_rows): over the normalised value f in [0, 1]
 * (LUT_SIZE texels, linear between centres), by the gradient's magnitude (WITH_GRADIENT, rows over
 * 0 .. TF2D_GRADIENT_MAX of the range per voxel); 0 below its range, `above` over it.
 * BRICKED: the volume in bricks, one dispatch a brick, each writing the texels whose sample lies in it
 * (march_common.glsl sample_volume's rule). WITH_LABEL_COLOURS: a region whose style's w is > 0 (the
 * Label Colours mode, 1 / voxel edge) holds the label map's medium instead: the shown label of the
 * voxel nearest the texel centre, its opacity over a voxel edge (modes/shading.py opacity_extinction).
 * WITH_MESHES: the scene's meshes add their surfaces' extinction (engine/illumination.py mesh_medium).
 * WITH_CUTTERS (cutter_shapes.glsl, the block holding the cutters alone, their matrices from index
 * space): a texel a HIDE cutter cuts away holds no medium of the volume, and the INSIDE cutters reshape
 * the region, as the march draws them (the meshes are not cut).
 * Invocation (x, y, z) is texel (k, j, i). */

vec3 volume_size()
{
  return dims.xyz;
}

float volume_at(vec3 p)
{
  p = clamp(p, vec3(0.0), volume_size() - 1.0);
#ifdef BRICKED
  vec3 uvw = (p - brick_first.xyz + 0.5) / brick_size.xyz;
#else
  vec3 uvw = (p + 0.5) / volume_size();
#endif
  return textureLod(volume_tex, uvw.zyx, 0.0).r;
}

#ifdef WITH_ENVELOPE
bool region_inside(vec3 p)
{
  vec3 f = vec3(textureSize(region_tex, 0).zyx);
  vec3 uvw = clamp((p + 0.5) / volume_size(), 0.5 / f, 1.0 - 0.5 / f);
  return textureLod(region_tex, uvw.zyx, 0.0).r > dims.w;
}
#elif defined(WITH_LABELS)
bool region_inside(vec3 p)     /* labels.glsl label_at */
{
  ivec3 v = ivec3(floor(clamp(p, vec3(0.0), volume_size() - 1.0) + 0.5));
  uint bits = uint(texelFetch(region_tex, ivec3(v.z / LABEL_BITS, v.y, v.x), 0).r);
  return ((bits >> uint(v.z % LABEL_BITS)) & 1u) != 0u;
}
#else
bool region_inside(vec3 p)
{
  return false;
}
#endif

#ifdef WITH_LABEL_COLOURS
/* The label map's extinction per world unit at p (as modes/labels.glsl corner_numbers, label_colour read it). */
float label_sigma(vec3 p, float inv_edge)
{
  ivec3 v = ivec3(floor(clamp(p, vec3(0.0), volume_size() - 1.0) + 0.5));
  uint texel = uint(texelFetch(label_numbers_tex, ivec3(v.z / LABEL_NUMBERS, v.y, v.x), 0).r);
  int number = int((texel >> uint(8 * (v.z % LABEL_NUMBERS))) & 255u);
  float a = texelFetch(label_colours_tex, ivec2(number, 0), 0).a;
  return -log(max(1.0 - a, OPAQUE_TRANSMITTANCE)) * inv_edge;
}
#endif

/* A region's table at (f, gradient), bilinear between texel centres, read by hand (as the twin). */
float table_at(int region, float f, float gradient)
{
  int rows = grid.w;
  float x = clamp(f, 0.0, 1.0) * float(LUT_SIZE - 1);
  int i = min(int(x), LUT_SIZE - 2);
  float y = clamp(gradient / TF2D_GRADIENT_MAX, 0.0, 1.0) * float(rows - 1);
  int j = min(int(y), max(rows - 2, 0));
  int row = region * rows + j;
  int next = row + min(rows - 1, 1);
  float a = mix(texelFetch(table_tex, ivec2(i, row), 0).r, texelFetch(table_tex, ivec2(i + 1, row), 0).r, x - float(i));
  float b = mix(texelFetch(table_tex, ivec2(i, next), 0).r, texelFetch(table_tex, ivec2(i + 1, next), 0).r,
                x - float(i));
  return mix(a, b, y - float(j));
}

void main()
{
  ivec3 texel = ivec3(gl_GlobalInvocationID);
  ivec3 t = texel.zyx;                         /* i, j, k */
  if (any(greaterThanEqual(t, grid.xyz))) {
    return;
  }
  vec3 p = (vec3(t) + 0.5) * volume_size() / vec3(grid.xyz) - 0.5;
#ifdef BRICKED
  ivec3 counts = ivec3(brick_counts.xyz);
  ivec3 b = min(ivec3(clamp(p, vec3(0.0), volume_size() - 1.0) / brick_stride.xyz), counts - 1);
  if ((b.x * counts.y + b.y) * counts.z + b.z != int(brick_stride.w)) {
    return;
  }
#endif
  bool inside = region_inside(p);
  bool cut_away = false;
#ifdef WITH_CUTTERS
  inside = cut_combine(inside, cut_force_at(p));
  cut_away = cut_hides(p);
#endif
  vec4 s = inside ? inside_style : outside_style;    /* low, 1 / width, above, 1 / voxel edge for labels */
  float f = (volume_at(p) - s.x) * s.y;
  float sigma = 0.0;
#ifdef WITH_LABEL_COLOURS
  if (s.w > 0.0) {
    sigma = label_sigma(p, s.w);
  }
  else
#endif
  if (f > 1.0) {
    sigma = s.z;
  }
  else if (f >= 0.0 && s.y != 0.0) {
    float gradient = 0.0;
#ifdef WITH_GRADIENT
    vec3 g = vec3(volume_at(p + vec3(1.0, 0.0, 0.0)) - volume_at(p - vec3(1.0, 0.0, 0.0)),
                  volume_at(p + vec3(0.0, 1.0, 0.0)) - volume_at(p - vec3(0.0, 1.0, 0.0)),
                  volume_at(p + vec3(0.0, 0.0, 1.0)) - volume_at(p - vec3(0.0, 0.0, 1.0)));
    gradient = 0.5 * length(g) * s.y;
#endif
    sigma = table_at(inside ? 1 : 0, f, gradient);
  }
  sigma = cut_away ? 0.0 : sigma;
#ifdef WITH_MESHES
  sigma += texelFetch(meshes_tex, texel, 0).r;
#endif
  imageStore(extinction_img, texel, vec4(sigma, inside ? 1.0 : 0.0, 0.0, 0.0));
}
