/* The cutters' shapes and what each does at a point (cutters.glsl is the march's use of them, along
 * its rays; the illumination volume's medium, illumination_extinction.comp, asks them at its texels):
 * frame.cutter_matrix[i] maps a point to cutter i's unit shape, frame.cutter_params[i] = (shape,
 * invert, operation: CUT_HIDE or how it makes the inside region, cap), frame.cutters.x their count,
 * which the loops run to as the CUTTER_COUNT define. reference/cutters.py is the twin. */

#ifdef WITH_CUTTERS
int cutter_count()
{
  return CUTTER_COUNT;      /* a define: the loops over the cutters unroll (llvmpipe: 0.85x the frame) */
}

bool cutter_inverted(int i)
{
  return frame.cutter_params[i].y > 0.5;
}

int cutter_operation(int i)
{
  return int(frame.cutter_params[i].z);
}

/* A HIDE cutter whose kept part of a ray may be two pieces (a shape the ray passes through). */
bool cutter_makes_holes(int i)
{
  return cutter_operation(i) == CUT_HIDE && !cutter_inverted(i) && int(frame.cutter_params[i].x) != CUTTER_PLANE;
}

/* Whether a world point lies in cutter i's shape (before invert). */
bool cutter_contains(int i, vec3 world)
{
  vec3 q = (frame.cutter_matrix[i] * vec4(world, 1.0)).xyz;
  int shape = int(frame.cutter_params[i].x);
  if (shape == CUTTER_PLANE) {
    return q.z < 0.0;
  }
  if (shape == CUTTER_SPHERE) {
    return dot(q, q) <= 1.0;
  }
  if (shape == CUTTER_CYLINDER) {
    return dot(q.xy, q.xy) <= 1.0 && abs(q.z) <= 1.0;
  }
  return all(lessThanEqual(abs(q), vec3(1.0)));
}

/* The INSIDE cutters' say on the region of a point (each one's membership given): -1 none, OUTSIDE
 * or INSIDE; the last that decides wins (the operations applied in order). */
int cut_fold(int force, int i, bool within)
{
  within = within != cutter_inverted(i);
  int op = cutter_operation(i);
  if (op == CUT_UNION) {
    return within ? INSIDE : force;
  }
  if (op == CUT_INTERSECT) {
    return within ? force : OUTSIDE;
  }
  return op == CUT_DIFFERENCE && within ? OUTSIDE : force;
}

int cut_force_at(vec3 world)
{
  int force = -1;
  int count = cutter_count();
  for (int i = 0; i < count; i++) {
    if (cutter_operation(i) != CUT_HIDE) {
      force = cut_fold(force, i, cutter_contains(i, world));
    }
  }
  return force;
}

/* Whether a point is cut away: in a HIDE cutter's shape, or outside it where inverted. */
bool cut_hides(vec3 world)
{
  bool hides = false;
  int count = cutter_count();
  for (int i = 0; i < count; i++) {
    hides = hides || (cutter_operation(i) == CUT_HIDE && cutter_contains(i, world) != cutter_inverted(i));
  }
  return hides;
}

bool cut_combine(bool inside, int force)
{
  return force < 0 ? inside : force == INSIDE;
}

/* Unit world normal of cutter i's surface at a world point on it. */
vec3 cutter_normal(int i, vec3 world)
{
  mat4 m = frame.cutter_matrix[i];
  vec3 q = (m * vec4(world, 1.0)).xyz;
  int shape = int(frame.cutter_params[i].x);
  vec3 n = vec3(0.0, 0.0, 1.0);
  if (shape == CUTTER_SPHERE) {
    n = q;
  }
  else if (shape == CUTTER_CYLINDER) {
    n = abs(q.z) > length(q.xy) ? vec3(0.0, 0.0, sign(q.z)) : vec3(q.xy, 0.0);
  }
  else if (shape == CUTTER_BOX) {
    vec3 a = abs(q);
    n = a.x >= a.y && a.x >= a.z ? vec3(sign(q.x), 0.0, 0.0) :
        (a.y >= a.z ? vec3(0.0, sign(q.y), 0.0) : vec3(0.0, 0.0, sign(q.z)));
  }
  return normalize(transpose(mat3(m)) * n);
}

bool cutter_caps(int i)
{
  return cutter_operation(i) == CUT_HIDE && frame.cutter_params[i].w > 0.5;
}

#endif
