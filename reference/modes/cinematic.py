"""Cinematic's numpy twin (gpu_shaders/modes/cinematic.glsl): the march's functions (its samples are
its trace's, so the march draws none), its per-ray state and finish, and `trace`, an independent
Monte Carlo estimate of the same image: the same medium (extinction density x ramp opacity, albedo
the ramp's colour, Henyey-Greenstein phase), the same next-event estimation (the scene's lights, the
World by one phase-sampled direction) and the same compositing (a camera path that collides hides
what lies behind), but with numpy's random numbers and one majorant for the whole volume in place
of the shader's per-cell ones, so that a test of the two against each other checks the majorants too.
The twin draws one region (the outside style everywhere). Its Kroes hybrid (a surface BRDF where the
gradient is strong), its lights' extents (a sun's cone, a sphere's disk, an area light's rectangle or
ellipse) and its World (a colour or a reference.environment map) are the shader's, written anew."""

from dataclasses import dataclass
import math

import numpy as np

from ...volume.sampling import box_interval, trilinear
from .. import cutters as cutter_twin
from .. import environment
from .. import ramp as ramp_table

HYBRID_SCALE = 25.0               # P(surface) = 1 - exp(-HYBRID_SCALE surface^3 m), m per voxel of the range
AREA_INTENSITY = 4.0              # an area light's on-axis intensity over a point's of the same power


@dataclass
class Style:
    low: float
    high: float
    inv_w: float
    density: float
    hull: tuple                   # (low, high) of the ramp's non-zero opacity; (1, 0) when none
    g: float
    bounces: int
    table: np.ndarray             # (LUT_SIZE, 4): the ramp at the texel centres
    surface: float = 0.0          # the hybrid's gradient factor (Kroes' g_f)
    specular: float = 0.2         # the surface BRDF's normalised Blinn-Phong share (Lambert's: 1 - it)
    shininess: float = 24.0       # and the lobe's exponent


def _hull(table, low, high, density):
    if not high > low or density <= 0.0:
        return (1.0, 0.0)
    positive = np.flatnonzero(table[:, 3] > 0.0)
    if positive.size == 0:
        return (1.0, 0.0)
    last = len(table) - 1
    a = low + max(positive[0] - 1, 0) / last * (high - low)
    b = low + min(positive[-1] + 1, last) / last * (high - low)
    return (a, b)


def style(region_style, data_range):
    s = region_style
    table = ramp_table.table(s.ramp_points())
    hull = _hull(table, s.low, s.high, s.density)
    inv_w = s.inverse_width() if hull[0] <= hull[1] else 0.0
    return Style(s.low, s.high, inv_w, s.density, hull, s.anisotropy, max(int(s.max_bounces), 1), table,
                 s.surface, s.surface_specular, max(s.surface_shininess, 1.0))


def sees(s, lo, hi):
    lo, hi = np.asarray(lo), np.asarray(hi)
    return (s.inv_w != 0.0) & (hi >= s.hull[0]) & (lo <= s.hull[1])


def visible(s, v):
    v = np.asarray(v)
    return (s.inv_w != 0.0) & (v >= s.hull[0]) & (v <= s.hull[1])


def accumulate(acc, state, rows, s, v, x):
    """The march never calls it (a tracing mode's samples are its trace's)."""
    return np.zeros(len(rows))


def stops_on_opacity(s):
    return True


def albedo(s, v):
    """The albedo of a collision at value v: the ramp's colour (the Denoising Albedo pass)."""
    v = np.asarray(v, np.float64)
    rgb = ramp_table.at(s.table, (v - s.low) * s.inv_w)[..., :3]
    return np.where(np.asarray(visible(s, v))[..., None], rgb, 0.0)


@dataclass
class State:
    hit: np.ndarray               # the camera path collided (per pixel)
    L: np.ndarray                 # the radiance it brought back
    depth: np.ndarray


def init(shape):
    from ...constants import FAR_DEPTH
    return State(np.zeros(shape, bool), np.zeros(shape + (3,)), np.full(shape, FAR_DEPTH))


def finish(acc, state):
    """A collided camera path's radiance where it collided, opacity 1."""
    hit = state.hit
    acc.C[hit] += (1.0 - acc.A[hit])[:, None] * state.L[hit]
    acc.A[hit] = 1.0
    first = hit & (acc.depth == init((1,)).depth[0])
    acc.depth[first] = state.depth[first]


def medium(s, values, p):
    """(extinction, albedo (m, 3)) at index positions p (m, 3)."""
    v = trilinear(values, p)
    rgba = ramp_table.at(s.table, (v - s.low) * s.inv_w)
    inside = visible(s, v)
    return np.where(inside, s.density * rgba[:, 3], 0.0), np.where(inside[:, None], rgba[:, :3], 0.0)


def phase(cos_theta, g):
    """Henyey-Greenstein, per steradian."""
    d = 1.0 + g * g - 2.0 * g * cos_theta
    return (1.0 - g * g) / (4.0 * math.pi * d * np.sqrt(d))


def _frame(axis):
    """Two unit vectors completing axis (m, 3) to an orthonormal frame, as the shader builds it."""
    helper = np.where(np.abs(axis[:, :1]) > 0.9, [[0.0, 1.0, 0.0]], [[1.0, 0.0, 0.0]])
    b1 = np.cross(axis, helper)
    b1 /= np.linalg.norm(b1, axis=1, keepdims=True)
    return b1, np.cross(axis, b1)


def _around(axis, cos_t, phi):
    """The unit vectors at cosines cos_t from axis (m, 3) and azimuths phi about it."""
    sin_t = np.sqrt(np.maximum(0.0, 1.0 - cos_t ** 2))
    b1, b2 = _frame(axis)
    out = cos_t[:, None] * axis + sin_t[:, None] * (np.cos(phi)[:, None] * b1 + np.sin(phi)[:, None] * b2)
    return out / np.linalg.norm(out, axis=1, keepdims=True)


def scatter(direction, g, rng):
    """Directions drawn from Henyey-Greenstein around direction (m, 3)."""
    m = len(direction)
    u = rng.random(m)
    if abs(g) < 1e-3:
        cos_t = 1.0 - 2.0 * u
    else:
        q = (1.0 - g * g) / (1.0 - g + 2.0 * g * u)
        cos_t = (1.0 + g * g - q * q) / (2.0 * g)
    cos_t = np.clip(cos_t, -1.0, 1.0)
    return _around(direction, cos_t, 2.0 * math.pi * rng.random(m))


class Medium:
    """The volume in world space, with one majorant for all of it; meshes_sigma: the scene's meshes'
    extinction over a grid on the volume's box (engine/illumination.py MeshMedium), which absorbs the
    bounces' and shadow rays (meshes True), not the camera's: at the texel nearest each point,
    floor((p + 0.5) m / n) as the shader reads it."""

    def __init__(self, values, index_to_world, s, meshes_sigma=None, cutters=()):
        self.values = np.asarray(values, np.float64)
        self.s = s
        self.index_to_world = np.asarray(index_to_world, np.float64)
        self.world_to_index = np.linalg.inv(self.index_to_world)
        self.cutters = tuple(cutters)       # reference/cutters.py: where a HIDE cutter cuts it, no medium
        self.n = np.array(self.values.shape, np.float64)
        self.mu = s.density * float(s.table[:, 3].max()) if s.inv_w != 0.0 else 0.0
        self.meshes = None if meshes_sigma is None else np.asarray(meshes_sigma, np.float64)
        self.mesh_mu = 0.0 if self.meshes is None else float(self.meshes.max())

    def mesh_sigma(self, p):
        m = np.array(self.meshes.shape)
        q = np.clip(np.floor((p + 0.5) * m / self.n), 0, m - 1).astype(np.int64)
        return self.meshes[q[:, 0], q[:, 1], q[:, 2]]

    def span(self, origin, direction):
        """(index origin, index direction, t_enter, t_exit) of world rays against the voxel box."""
        o_i = origin @ self.world_to_index[:3, :3].T + self.world_to_index[:3, 3]
        d_i = direction @ self.world_to_index[:3, :3].T
        t0, t1 = box_interval(o_i, d_i, -0.5, self.n - 0.5)
        return o_i, d_i, np.maximum(t0, 0.0), t1

    def _track(self, origin, direction, rng, t_max, ratio, meshes=True):
        """Tentative collisions at the majorant along world rays up to the box (and t_max): delta
        tracking (ratio False) stops each at its first real collision, ratio tracking weighs each by
        its null probability. (collided, t, albedo, transmittance) per ray."""
        o_i, d_i, t, t1 = self.span(origin, direction)
        if t_max is not None:
            t1 = np.minimum(t1, t_max)
        meshes = meshes and self.meshes is not None
        mu = self.mu + (self.mesh_mu if meshes else 0.0)
        m = len(origin)
        hit, albedo, T = np.zeros(m, bool), np.zeros((m, 3)), np.ones(m)
        active = (t < t1) & (mu > 0.0)
        while active.any():
            rows = np.flatnonzero(active)
            t[rows] -= np.log(1.0 - rng.random(rows.size)) / mu
            out = t[rows] >= t1[rows]
            active[rows[out]] = False
            rows = rows[~out]
            p = o_i[rows] + t[rows, None] * d_i[rows]
            sigma, a = medium(self.s, self.values, p)
            if self.cutters:
                world = p @ self.index_to_world[:3, :3].T + self.index_to_world[:3, 3]
                sigma = np.where(cutter_twin.hidden(self.cutters, world), 0.0, sigma)
            if meshes:
                mesh = self.mesh_sigma(p)
                total = sigma + mesh
                a = a * np.where(total > 0.0, sigma / np.where(total > 0.0, total, 1.0), 0.0)[:, None]
                sigma = total
            if ratio:
                T[rows] *= np.maximum(1.0 - sigma / mu, 0.0)
                active[rows[T[rows] <= 1e-6]] = False
                continue
            real = rng.random(rows.size) * mu < sigma
            hit[rows[real]] = True
            albedo[rows[real]] = a[real]
            active[rows[real]] = False
        return hit, t, albedo, T

    def collide(self, origin, direction, rng, t_max=None, meshes=True):
        """Delta tracking: (collided, t, albedo) of each ray."""
        return self._track(origin, direction, rng, t_max, False, meshes)[:3]

    def transmittance(self, origin, direction, rng, t_max=None):
        """Ratio tracking."""
        return self._track(origin, direction, rng, t_max, True)[3]


def cone(axis, cos_max, rng):
    """Directions within the cone of cosine cos_max about axis (m, 3), uniform over its solid angle."""
    m = len(axis)
    cos_t = 1.0 - rng.random(m) * (1.0 - cos_max)
    return _around(axis, cos_t, 2.0 * math.pi * rng.random(m))


def disk(m, rng):
    """(m, 2) points of the unit disk, uniform over its area."""
    r = np.sqrt(rng.random(m))
    phi = 2.0 * math.pi * rng.random(m)
    return np.stack([r * np.cos(phi), r * np.sin(phi)], axis=1)


def cosine(normal, rng):
    """Cosine-distributed directions about normal (m, 3)."""
    q = disk(len(normal), rng)
    b1, b2 = _frame(normal)
    out = q[:, :1] * b1 + q[:, 1:] * b2 + np.sqrt(np.maximum(0.0, 1.0 - np.sum(q * q, axis=1)))[:, None] * normal
    return out / np.linalg.norm(out, axis=1, keepdims=True)


def light_sample(light, world_pos, rng):
    """(l, e, distance) of a light seen from world_pos (m, 3): the unit direction towards a point
    drawn on its extent, the irradiance it sends across a surface facing it, the distance (None: a
    sun). Blender's conventions: a sun's strength is its irradiance, a point's power P gives
    P / (4 pi^2 d^2), an area light AREA_INTENSITY times that along its normal, with the cosine."""
    m = len(world_pos)
    colour = np.asarray(light.color, np.float64) * light.energy
    if light.kind == 'SUN':
        l = -np.asarray(light.direction, np.float64) * np.ones((m, 1))
        if light.size > 0.0:
            l = cone(l, math.cos(0.5 * min(light.size, math.pi)), rng)
        return l, colour * np.ones((m, 1)), None
    target = np.asarray(light.position, np.float64) * np.ones((m, 1))
    if light.area_u:
        q = disk(m, rng) if light.area_disk else 2.0 * rng.random((m, 2)) - 1.0
        target = target + q[:, :1] * np.asarray(light.area_u) + q[:, 1:] * np.asarray(light.area_v)
    elif light.size > 0.0:
        axis = target - world_pos
        axis /= np.linalg.norm(axis, axis=1, keepdims=True)
        b1, b2 = _frame(axis)
        q = light.size * disk(m, rng)
        target = target + q[:, :1] * b1 + q[:, 1:] * b2
    to_light = target - world_pos
    distance = np.linalg.norm(to_light, axis=1)
    l = to_light / distance[:, None]
    e = colour / (4.0 * math.pi ** 2) / distance[:, None] ** 2
    if light.kind == 'SPOT':
        cos_half = math.cos(light.spot_size / 2.0)
        width = max(light.spot_blend * (1.0 - cos_half), 1e-6)
        x = np.clip((l @ -np.asarray(light.direction, np.float64) - cos_half) / width, 0.0, 1.0)
        e = e * (x * x * (3.0 - 2.0 * x))[:, None]
    if light.area_u:
        normal = np.cross(light.area_u, light.area_v)
        e = e * (AREA_INTENSITY * np.maximum(l @ (normal / np.linalg.norm(normal)), 0.0))[:, None]
    return l, e, distance


def world_radiance(world, directions):
    """The World's radiance from each direction: a colour (3,) or an environment map (h, w, 3)."""
    world = np.asarray(world, np.float64)
    if world.ndim == 3:
        return environment.lookup(world, directions)
    return world * np.ones((len(directions), 1))


def world_dark(world):
    world = np.asarray(world, np.float64)
    return world.ndim == 1 and not world.max() > 0.0


def direct(med, world_pos, direction, lights, world, rng):
    """Next-event estimation at volume collisions: lights (reference.style.Light) and the World."""
    g = med.s.g
    out = np.zeros((len(world_pos), 3))
    for light in lights:
        l, e, distance = light_sample(light, world_pos, rng)
        T = med.transmittance(world_pos, l, rng, distance)
        out += e * (phase(np.sum(direction * l, axis=1), g) * T)[:, None]
    if not world_dark(world):
        w = scatter(direction, g, rng)
        out += world_radiance(world, w) * med.transmittance(world_pos, w, rng)[:, None]
    return out


def brdf(s, n, v, l, albedo):
    """The hybrid's surface BRDF (m, 3): Lambert albedo x (1 - specular) / pi plus specular (k + 8) / 8 pi
    cos^k of the half vector, 0 where l is below the surface."""
    h = l + v
    h /= np.linalg.norm(h, axis=1, keepdims=True)
    nh = np.maximum(np.sum(n * h, axis=1), 0.0)
    f = albedo * ((1.0 - s.specular) / math.pi) + (s.specular * (s.shininess + 8.0) / (8.0 * math.pi) * nh ** s.shininess)[:, None]
    return np.where((np.sum(n * l, axis=1) > 0.0)[:, None], f, 0.0)


def direct_surface(med, world_pos, v, n, albedo, lights, world, rng):
    """Next-event estimation at surface events: the lights through the BRDF and the cosine, the World
    by one cosine-distributed direction."""
    out = np.zeros((len(world_pos), 3))
    for light in lights:
        l, e, distance = light_sample(light, world_pos, rng)
        f = brdf(med.s, n, v, l, albedo) * np.maximum(np.sum(n * l, axis=1), 0.0)[:, None]
        out += e * f * med.transmittance(world_pos, l, rng, distance)[:, None]
    if not world_dark(world):
        w = cosine(n, rng)
        out += world_radiance(world, w) * math.pi * brdf(med.s, n, v, w, albedo) * \
            med.transmittance(world_pos, w, rng)[:, None]
    return out


def surface_events(med, world_pos, direction, rng):
    """Kroes' hybrid at collisions: which scatter by the BRDF (probability 1 - exp(-HYBRID_SCALE
    surface^3 m), m the central-difference gradient's magnitude in fractions of the range per voxel)
    and their normals, turned towards where the paths came from."""
    s = med.s
    m = len(world_pos)
    if s.surface <= 0.0 or m == 0:
        return np.zeros(m, bool), np.zeros((m, 3))
    p = world_pos @ med.world_to_index[:3, :3].T + med.world_to_index[:3, 3]
    g = np.stack([trilinear(med.values, p + e) - trilinear(med.values, p - e) for e in np.eye(3)], axis=1)
    per_voxel = 0.5 * np.linalg.norm(g, axis=1) * s.inv_w
    surface = rng.random(m) < 1.0 - np.exp(-HYBRID_SCALE * s.surface ** 3 * per_voxel)
    n = g @ med.world_to_index[:3, :3]
    length = np.linalg.norm(n, axis=1, keepdims=True)
    n = np.where(length > 1e-20, n / np.maximum(length, 1e-30), 0.0)
    n = np.where((np.sum(n * direction, axis=1) > 0.0)[:, None], -n, n)
    return surface & (length[:, 0] > 1e-20), n


def trace(values, index_to_world, region_style, data_range, view, proj, full_size, lights=(), world=(0.0, 0.0, 0.0),
          samples=64, seed=0, rect=None, meshes_sigma=None, cutters=()):
    """Monte Carlo estimate of the premultiplied RGBA of each pixel of rect (default: the whole frame)
    lit by lights (reference.style.Light) and world (a colour, or a reference.environment map (h, w, 3)),
    over `samples` independent paths, without what lies behind (composite it under: C + (1 - A) B),
    and the standard error of the mean of each channel: ((h, w, 4), (h, w, 4))."""
    from ..mida import pixel_rays
    rng = np.random.default_rng(seed)
    s = style(region_style, data_range)
    med = Medium(values, index_to_world, s, meshes_sigma, cutters)
    rect = rect or (0, 0, *full_size)
    ndc_to_world = np.linalg.inv(np.asarray(proj, np.float64) @ np.asarray(view, np.float64))
    origin, direction, seg_len, _, _ = pixel_rays(ndc_to_world, full_size, rect)
    h, w = origin.shape[:2]
    origin = np.repeat(origin.reshape(-1, 3), samples, axis=0)
    direction = np.repeat(direction.reshape(-1, 3), samples, axis=0)
    hit, t, albedo = med.collide(origin, direction, rng, np.repeat(seg_len.ravel(), samples), meshes=False)
    radiance = np.zeros((len(origin), 3))
    rows = np.flatnonzero(hit)
    pos, d, beta = origin[rows] + t[rows, None] * direction[rows], direction[rows], np.ones((rows.size, 3))
    albedo = albedo[rows]
    for bounce in range(1, s.bounces + 1):
        surface, n = surface_events(med, pos, d, rng)
        vol = ~surface
        add = np.zeros((rows.size, 3))
        add[surface] = beta[surface] * direct_surface(med, pos[surface], -d[surface], n[surface], albedo[surface],
                                                      lights, world, rng)
        beta[vol] = beta[vol] * albedo[vol]
        add[vol] = beta[vol] * direct(med, pos[vol], d[vol], lights, world, rng)
        radiance[rows] += add
        if bounce == s.bounces or rows.size == 0:
            break
        new_d = np.empty_like(d)
        new_d[vol] = scatter(d[vol], s.g, rng)
        new_d[surface] = cosine(n[surface], rng)
        beta[surface] = beta[surface] * math.pi * brdf(s, n[surface], -d[surface], new_d[surface], albedo[surface])
        d = new_d
        again, t2, albedo = med.collide(pos, d, rng)
        rows, pos, d, beta, albedo = rows[again], pos[again] + t2[again, None] * d[again], d[again], beta[again], \
            albedo[again]
    rgba = np.concatenate([radiance, hit[:, None].astype(np.float64)], axis=1).reshape(h * w, samples, 4)
    mean = rgba.mean(axis=1)
    error = rgba.std(axis=1, ddof=1) / math.sqrt(samples) if samples > 1 else np.full_like(mean, np.inf)
    return mean.reshape(h, w, 4), error.reshape(h, w, 4)
