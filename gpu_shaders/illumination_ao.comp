/* One pass of the ambient occlusion (engine/illumination.py; twin reference/illumination.py
 * occlusion): volumetric obscurance (Loos and Sloan 2010) over a box of half-width window.x texels
 * along each axis (the style's radius), as three box means, one axis a pass. AO_FIRST reads the medium
 * and turns it into occupancy, 1 - exp(-sigma radius); AO_LAST writes the occlusion, 1 - the mean
 * occupancy (what the neighbourhood lets through: a flat opaque wall leaves 1/2 at its face, a
 * crease less; Loos and Sloan's doubling would leave every convex or thin shape at 1), into light_img's alpha for
 * the texels of the regions in window.y's bits (1 outside, 2 inside). Outside the grid nothing
 * occupies. Invocation (x, y, z) is texel (k, j, i). */

float source_at(ivec3 t)
{
  if (any(lessThan(t, ivec3(0))) || any(greaterThanEqual(t, grid.xyz))) {
    return 0.0;
  }
#ifdef AO_FIRST
  return 1.0 - exp(-imageLoad(src_img, t.zyx).r * radius.x);
#else
  return imageLoad(src_img, t.zyx).r;
#endif
}

void main()
{
  ivec3 texel = ivec3(gl_GlobalInvocationID);
  ivec3 t = texel.zyx;
  if (any(greaterThanEqual(t, grid.xyz))) {
    return;
  }
  ivec3 e = ivec3(0);
  e[grid.w] = 1;
  float sum = 0.0;
  for (int o = -window.x; o <= window.x; o++) {
    sum += source_at(t + o * e);
  }
  float mean = sum / float(2 * window.x + 1);
#ifdef AO_LAST
  int region = int(imageLoad(extinction_img, texel).g + 0.5);
  if ((window.y & (1 << region)) != 0) {
    vec4 light = imageLoad(light_img, texel);
    light.a = 1.0 - mean;
    imageStore(light_img, texel, light);
  }
#else
  imageStore(dst_img, texel, vec4(mean, 0.0, 0.0, 0.0));
#endif
}
