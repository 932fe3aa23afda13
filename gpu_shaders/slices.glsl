/* Slice planes (MPR): rectangles in the scene that show the scan's values, blended into the march at
 * their true depth as events (like the mesh layers), and optionally cutting the volume on the camera's
 * side of their plane. Compiled in only with WITH_SLICES (a frame without slices is the same code).
 * Each slice's frame.slice_x, slice_y, slice_z rows map a world point to the rectangle's coordinates
 * (x, y in [-1, 1] on it; z: the signed world distance from its plane); slice_style holds its window
 * (low, 1 / width), opacity and source (0 grey, 1 the outside style's ramp row, 2 the inside's),
 * slice_flags its nearest-voxel flag, cut flag and the camera's side of the plane (volume/slicing.py,
 * engine/frame.py slice_members). The numpy twin is reference/slices.py. */

#ifdef WITH_SLICES
struct Slices {
  float t[MAX_SLICES];           /* where the ray meets each slice inside the voxel box, NO_HIT where not or once blended */
  int next;                      /* the nearest one left, -1 when none */
  float t_next;                  /* its ray parameter, NO_HIT when none */
};

/* The nearest slice left on the ray (the lower number first where two meet the ray at one t). */
void slices_advance(inout Slices s)
{
  s.next = -1;
  s.t_next = NO_HIT;
  for (int i = 0; i < MAX_SLICES; i++) {
    if (s.t[i] < s.t_next) {
      s.t_next = s.t[i];
      s.next = i;
    }
  }
}

/* The slices this ray meets within its interval [t_enter, t_exit] (the voxel box, the opaque meshes). */
Slices slices_on_ray(Ray r)
{
  Slices s;
  int count = int(frame.slices.x);
  for (int i = 0; i < MAX_SLICES; i++) {
    s.t[i] = NO_HIT;
    float dz = dot(frame.slice_z[i].xyz, r.dir);
    if (i >= count || dz == 0.0) {
      continue;
    }
    float t = -dot(frame.slice_z[i], vec4(r.origin, 1.0)) / dz;
    vec4 p = vec4(r.origin + t * r.dir, 1.0);
    if (t >= r.t_enter && t <= r.t_exit && abs(dot(frame.slice_x[i], p)) <= 1.0
        && abs(dot(frame.slice_y[i], p)) <= 1.0) {
      s.t[i] = t;
    }
  }
  slices_advance(s);
  return s;
}

/* The samples' interval with the volume cut away on the camera's side of every cutting slice's plane
 * (the whole plane, not only its rectangle): the part of the ray where side * z <= 0. */
vec2 slices_cut(vec2 visible, Ray r)
{
  int count = int(frame.slices.x);
  for (int i = 0; i < count; i++) {
    vec4 flags = frame.slice_flags[i];
    if (flags.y < 0.5 || flags.z == 0.0) {
      continue;
    }
    float z0 = flags.z * dot(frame.slice_z[i], vec4(r.origin, 1.0));
    float dz = flags.z * dot(frame.slice_z[i].xyz, r.dir);
    if (dz < 0.0) {
      visible.x = max(visible.x, -z0 / dz);
    } else if (dz > 0.0) {
      visible.y = min(visible.y, -z0 / dz);
    } else if (z0 > 0.0) {
      visible.y = -1.0;      /* the ray runs on the camera's side: nothing left */
    }
  }
  return visible;
}

/* Blend the slice the march has reached under what is in front of it, and move to the next; true
 * when it was opaque (nothing behind it shows: the march ends). */
bool blend_next_slice(inout Composite acc, inout Slices s, Ray r)
{
  int i = s.next;
  float t = s.t_next;
  vec3 p = r.o_i + t * r.d_i;
  if (frame.slice_flags[i].x > 0.5) {
    p = floor(p + 0.5);      /* nearest voxel */
  }
  vec4 style = frame.slice_style[i];
  float f = clamp((sample_volume(p) - style.x) * style.y, 0.0, 1.0);
  vec3 c = style.w > 0.5 ? ramp_at(region_style(style.w > 1.5), f).rgb : vec3(f);
  blend_under(acc, vec4(c * style.z, style.z), r, t);
  s.t[i] = NO_HIT;
  slices_advance(s);
  return style.z >= 1.0;
}
#endif
