/* Blender's metaball element term (envelope/field.py), q in element space.
 * Type codes: 0 ball, 4 capsule, 5 plane, 6 ellipsoid, 7 cube. */
float element_term(vec3 q, float radius2, float strength, int kind, vec3 size)
{
  if (kind == 4 || kind == 5 || kind == 7) { /* capsule, plane, cube flatten x (and y, z) */
    q.x = sign(q.x) * max(abs(q.x) - size.x, 0.0);
  }
  if (kind == 5 || kind == 7) {
    q.y = sign(q.y) * max(abs(q.y) - size.y, 0.0);
  }
  if (kind == 7) {
    q.z = sign(q.z) * max(abs(q.z) - size.z, 0.0);
  }
  if (kind == 6) {
    q /= size;
  }
  float d = 1.0 - dot(q, q) / radius2;
  return d > 0.0 ? strength * d * d * d : 0.0;
}

