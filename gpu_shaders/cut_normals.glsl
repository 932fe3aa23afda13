/* Consistent clipping (Weiskopf, Engel and Ertl, 2003), compiled in with WITH_CUT_NORMALS (a style shades
 * and a cut exists: gpu_shaders.cut_normal_defines): a shaded sample next to a cut takes the cut's own
 * normal instead of the gradient's, which in noisy, homogeneous tissue points anywhere. The twin and the
 * rules (which cuts count, the layer, the blend) are reference/cut_normals.py.
 * frame.cut_normals = (w: the layer's width in world units, 1 where the 3D envelope cuts, 1 where the 2D
 * envelope cuts, 0); a cutter counts where frame.cutter_cap[i].w is 1. */

#ifdef WITH_CUT_NORMALS
/* The nearest cut so far: its distance (world units) and unit world normal. */
struct CutNear {
  float d;
  vec3 n;
};

void cut_nearer(inout CutNear c, float d, vec3 n)
{
  if (d < c.d) {
    c = CutNear(d, n);
  }
}

/* A level set's distance |value| / |grad| where it is under 2 w (else NO_HIT), its gradient's direction. */
void cut_level(inout CutNear c, float value, vec3 grad)
{
  float len = length(grad);
  if (abs(value) < 2.0 * frame.cut_normals.x * len) {
    cut_nearer(c, abs(value) / len, grad / len);
  }
}

#ifdef WITH_SCREEN
/* The screen field minus its threshold at a world point, and its world gradient (the uv gradient through
 * the camera's projection: the 2D envelope's wall is a generalised cylinder along the view). */
float screen_cut_value(vec3 world, out vec3 grad)
{
  mat4 m = frame.world_to_camera;
  vec4 cam = m * vec4(world, 1.0);
  float w = abs(cam.w) > 1.0e-30 ? cam.w : 1.0e-30;
  vec2 uv = cam.xy / w * 0.5 + 0.5;
  float value = 0.0;
  vec2 g = vec2(0.0);
  float aspect = frame.screen.z;
  int count = int(frame.screen.x);
  for (int i = 0; i < count; i++) {
    vec4 s = frame.strokes[i];
    vec2 d2 = (uv - s.xy) * vec2(aspect, 1.0);
    float d = 1.0 - dot(d2, d2) / (s.z * s.z);
    if (d > 0.0) {
      value += s.w * d * d * d;
      g += (-6.0 * s.w * d * d / (s.z * s.z)) * d2 * vec2(aspect, 1.0);
    }
  }
  vec3 row0 = vec3(m[0][0], m[1][0], m[2][0]);
  vec3 row1 = vec3(m[0][1], m[1][1], m[2][1]);
  vec3 row3 = vec3(m[0][3], m[1][3], m[2][3]);
  vec3 du = 0.5 * (row0 * w - cam.x * row3) / (w * w);
  vec3 dv = 0.5 * (row1 * w - cam.y * row3) / (w * w);
  grad = cam.w > 0.0 ? g.x * du + g.y * dv : vec3(0.0);
  return value - frame.screen.y;
}
#endif

#ifdef WITH_CUTTERS
/* Cutter i's surface: distance and normal at a world point (reference/cutters.py surface_distance). */
void cutter_near(inout CutNear c, int i, vec3 world)
{
  mat4 m = frame.cutter_matrix[i];
  vec3 q = (m * vec4(world, 1.0)).xyz;
  mat3 rows = transpose(mat3(m));       /* column a: q_a's world gradient */
  vec3 lengths = vec3(length(rows[0]), length(rows[1]), length(rows[2]));
  int shape = int(frame.cutter_params[i].x);
  float d;
  vec3 n;
  if (shape == CUTTER_PLANE) {
    d = abs(q.z) / lengths.z;
    n = rows[2] / lengths.z;
  }
  else if (shape == CUTTER_BOX) {
    vec3 faces = (abs(q) - 1.0) / lengths;
    int a = faces.x >= faces.y && faces.x >= faces.z ? 0 : (faces.y >= faces.z ? 1 : 2);
    d = abs(faces[a]);
    n = rows[a] / lengths[a];
  }
  else {
    vec3 v = shape == CUTTER_SPHERE ? q : vec3(q.xy, 0.0);
    float size = length(v);
    vec3 grad = mat3(rows) * (v / max(size, 1.0e-30));
    float len = max(length(grad), 1.0e-30);
    d = (size - 1.0) / len;
    n = grad / len;
    if (shape == CUTTER_CYLINDER) {
      float cap = (abs(q.z) - 1.0) / lengths.z;
      n = cap > d ? rows[2] / lengths.z : n;
      d = max(d, cap);
    }
    d = abs(d);
  }
  if (d < 2.0 * frame.cut_normals.x) {
    cut_nearer(c, d, n);
  }
}
#endif

/* The shading normal of a sample whose gradient's normal is n: the nearest cut's within w, blended into
 * n over the next w (smoothstep), both turned towards the viewer first. */
vec3 cut_normal_blend(Sample x, vec3 n)
{
  vec3 world = x.origin + x.t * x.dir;
  CutNear c = CutNear(NO_HIT, vec3(0.0));
  bool in_screen = false;
#ifdef WITH_SCREEN
  if (frame.cut_normals.z > 0.5 && frame.screen.x > 0.0) {
    vec3 grad;
    float value = screen_cut_value(world, grad);
    in_screen = value > 0.0;
    cut_level(c, value, grad);
  }
#endif
#ifdef WITH_ENVELOPE
  if (frame.cut_normals.y > 0.5 && frame.envelope.w > 0.0 && !in_screen) {   /* none where the 2D envelope holds the ray */
    vec3 h = frame.dims.xyz / frame.envelope.xyz;     /* one field texel, in voxels */
    vec3 g = vec3(field_at(x.p + vec3(h.x, 0.0, 0.0)) - field_at(x.p - vec3(h.x, 0.0, 0.0)),
                  field_at(x.p + vec3(0.0, h.y, 0.0)) - field_at(x.p - vec3(0.0, h.y, 0.0)),
                  field_at(x.p + vec3(0.0, 0.0, h.z)) - field_at(x.p - vec3(0.0, 0.0, h.z))) / (2.0 * h);
    cut_level(c, field_at(x.p) - frame.envelope.w, transpose(mat3(frame.world_to_index)) * g);
  }
#endif
#ifdef WITH_CUTTERS
  int count = cutter_count();
  for (int i = 0; i < count; i++) {
    if (frame.cutter_cap[i].w > 0.5) {
      cutter_near(c, i, world);
    }
  }
#endif
  float w = frame.cut_normals.x;
  float weight = 1.0 - smoothstep(w, 2.0 * w, c.d);
  vec3 v = -x.dir;
  vec3 mixed = mix(dot(n, v) < 0.0 ? -n : n, dot(c.n, v) < 0.0 ? -c.n : c.n, weight);
  float len = length(mixed);
  return weight > 0.0 && len > 1.0e-20 ? mixed / len : n;
}
#endif
