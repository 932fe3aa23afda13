"""The scene lights' extents as the path tracer samples them (soft shadows): a sun's cone of its
angle, a point or spot light's sphere of its radius (Blender's shadow_soft_size), an area light's
rectangle or ellipse. The uniform block's light_shape, light_u, light_v members, beside
modes/shading.py light_uniforms' light_pos, light_color, light_dir (the same lights, the same order).
bpy-free."""

import math

import numpy as np

from ..constants import MAX_LIGHTS

# an area light's on-axis intensity over an isotropic point's of the same power: a Lambertian emitter
# sends 1 / pi of its power per steradian along its normal, a point 1 / (4 pi) (measured in Cycles too:
# an area light of 100 W over a white plane 1 m below, 10.2; a point light, 2.55)
AREA_INTENSITY = 4.0
# light_shape's kinds
SHARP, SUN_CONE, SPHERE, RECTANGLE, ELLIPSE = range(5)


def members(lights):
    """The block's light_shape, light_u, light_v members (the lights' extents, in light_uniforms'
    order): shape = (kind, a, 0, 0) with kind SHARP (a point or a sun of no angle), SUN_CONE (a = the
    cosine of half its angle), SPHERE (point, spot: a = its radius), RECTANGLE or ELLIPSE (area lights:
    light_u, light_v their half axes; a = AREA_INTENSITY)."""
    shape, u, v = (np.zeros((MAX_LIGHTS, 4)) for _ in range(3))
    for i, light in enumerate(list(lights)[:MAX_LIGHTS]):
        if light.area_u:
            shape[i] = [ELLIPSE if light.area_disk else RECTANGLE, AREA_INTENSITY, 0.0, 0.0]
            u[i, :3], v[i, :3] = light.area_u, light.area_v
        elif light.kind == 'SUN' and light.size > 0.0:
            shape[i] = [SUN_CONE, math.cos(0.5 * min(light.size, math.pi)), 0.0, 0.0]
        elif light.kind != 'SUN' and light.size > 0.0:
            shape[i] = [SPHERE, light.size, 0.0, 0.0]
    return {"light_shape": shape.ravel(), "light_u": u.ravel(), "light_v": v.ravel()}
