"""Cinematic's numpy twin (gpu_shaders/modes/cinematic.glsl): the march's functions (its samples are
its trace's, so the march draws none), its per-ray state and finish, and `trace`, an independent
Monte Carlo estimate of the same image: the same medium (extinction density x ramp opacity, albedo
the ramp's colour, Henyey-Greenstein phase), the same next-event estimation (the scene's lights, the
World by one phase-sampled direction) and the same compositing (a camera path that collides hides
what lies behind), but with numpy's random numbers and one majorant for the whole volume in place
of the shader's per-cell ones, so that a test of the two against each other checks the majorants too.
The twin draws one region (the outside style everywhere)."""

from dataclasses import dataclass
import math

import numpy as np

from ...volume.sampling import box_interval, trilinear
from .. import ramp as ramp_table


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
    return Style(s.low, s.high, inv_w, s.density, hull, s.anisotropy, max(int(s.max_bounces), 1), table)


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
    sin_t = np.sqrt(np.maximum(0.0, 1.0 - cos_t ** 2))
    phi = 2.0 * math.pi * rng.random(m)
    helper = np.where(np.abs(direction[:, :1]) > 0.9, [[0.0, 1.0, 0.0]], [[1.0, 0.0, 0.0]])
    b1 = np.cross(direction, helper)
    b1 /= np.linalg.norm(b1, axis=1, keepdims=True)
    b2 = np.cross(direction, b1)
    out = cos_t[:, None] * direction + sin_t[:, None] * (np.cos(phi)[:, None] * b1 + np.sin(phi)[:, None] * b2)
    return out / np.linalg.norm(out, axis=1, keepdims=True)


class Medium:
    """The volume in world space, with one majorant for all of it."""

    def __init__(self, values, index_to_world, s):
        self.values = np.asarray(values, np.float64)
        self.s = s
        self.world_to_index = np.linalg.inv(np.asarray(index_to_world, np.float64))
        self.n = np.array(self.values.shape, np.float64)
        self.mu = s.density * float(s.table[:, 3].max()) if s.inv_w != 0.0 else 0.0

    def span(self, origin, direction):
        """(index origin, index direction, t_enter, t_exit) of world rays against the voxel box."""
        o_i = origin @ self.world_to_index[:3, :3].T + self.world_to_index[:3, 3]
        d_i = direction @ self.world_to_index[:3, :3].T
        t0, t1 = box_interval(o_i, d_i, -0.5, self.n - 0.5)
        return o_i, d_i, np.maximum(t0, 0.0), t1

    def _track(self, origin, direction, rng, t_max, ratio):
        """Tentative collisions at the majorant along world rays up to the box (and t_max): delta
        tracking (ratio False) stops each at its first real collision, ratio tracking weighs each by
        its null probability. (collided, t, albedo, transmittance) per ray."""
        o_i, d_i, t, t1 = self.span(origin, direction)
        if t_max is not None:
            t1 = np.minimum(t1, t_max)
        m = len(origin)
        hit, albedo, T = np.zeros(m, bool), np.zeros((m, 3)), np.ones(m)
        active = (t < t1) & (self.mu > 0.0)
        while active.any():
            rows = np.flatnonzero(active)
            t[rows] -= np.log(1.0 - rng.random(rows.size)) / self.mu
            out = t[rows] >= t1[rows]
            active[rows[out]] = False
            rows = rows[~out]
            sigma, a = medium(self.s, self.values, o_i[rows] + t[rows, None] * d_i[rows])
            if ratio:
                T[rows] *= np.maximum(1.0 - sigma / self.mu, 0.0)
                active[rows[T[rows] <= 1e-6]] = False
                continue
            real = rng.random(rows.size) * self.mu < sigma
            hit[rows[real]] = True
            albedo[rows[real]] = a[real]
            active[rows[real]] = False
        return hit, t, albedo, T

    def collide(self, origin, direction, rng, t_max=None):
        """Delta tracking: (collided, t, albedo) of each ray."""
        return self._track(origin, direction, rng, t_max, False)[:3]

    def transmittance(self, origin, direction, rng, t_max=None):
        """Ratio tracking."""
        return self._track(origin, direction, rng, t_max, True)[3]


def direct(med, world_pos, direction, lights, world, rng):
    """Next-event estimation at collisions: lights (reference.style.Light) and the World's colour."""
    g = med.s.g
    out = np.zeros((len(world_pos), 3))
    for light in lights:
        colour = np.asarray(light.color, np.float64) * light.energy
        if light.kind == 'SUN':
            l = -np.asarray(light.direction, np.float64) * np.ones((len(world_pos), 1))
            e = colour * np.ones((len(world_pos), 1))
            distance = None
        else:
            to_light = np.asarray(light.position, np.float64) - world_pos
            distance = np.linalg.norm(to_light, axis=1)
            l = to_light / distance[:, None]
            e = colour / (4.0 * math.pi ** 2) / distance[:, None] ** 2
            if light.kind == 'SPOT':
                cos_half = math.cos(light.spot_size / 2.0)
                width = max(light.spot_blend * (1.0 - cos_half), 1e-6)
                x = np.clip((l @ -np.asarray(light.direction, np.float64) - cos_half) / width, 0.0, 1.0)
                e = e * (x * x * (3.0 - 2.0 * x))[:, None]
        T = med.transmittance(world_pos, l, rng, distance)
        out += e * (phase(np.sum(direction * l, axis=1), g) * T)[:, None]
    world = np.asarray(world, np.float64)
    if world.max() > 0.0:
        w = scatter(direction, g, rng)
        out += world * med.transmittance(world_pos, w, rng)[:, None]
    return out


def trace(values, index_to_world, region_style, data_range, view, proj, full_size, lights=(), world=(0.0, 0.0, 0.0),
          samples=64, seed=0, rect=None):
    """Monte Carlo estimate of the premultiplied RGBA of each pixel of rect (default: the whole frame)
    over `samples` independent paths, without what lies behind (composite it under: C + (1 - A) B),
    and the standard error of the mean of each channel: ((h, w, 4), (h, w, 4))."""
    from ..mida import pixel_rays
    rng = np.random.default_rng(seed)
    s = style(region_style, data_range)
    med = Medium(values, index_to_world, s)
    rect = rect or (0, 0, *full_size)
    ndc_to_world = np.linalg.inv(np.asarray(proj, np.float64) @ np.asarray(view, np.float64))
    origin, direction, seg_len, _, _ = pixel_rays(ndc_to_world, full_size, rect)
    h, w = origin.shape[:2]
    origin = np.repeat(origin.reshape(-1, 3), samples, axis=0)
    direction = np.repeat(direction.reshape(-1, 3), samples, axis=0)
    hit, t, albedo = med.collide(origin, direction, rng, np.repeat(seg_len.ravel(), samples))
    radiance = np.zeros((len(origin), 3))
    rows = np.flatnonzero(hit)
    pos, d, beta = origin[rows] + t[rows, None] * direction[rows], direction[rows], np.ones((rows.size, 3))
    albedo = albedo[rows]
    for bounce in range(1, s.bounces + 1):
        beta = beta * albedo
        radiance[rows] += beta * direct(med, pos, d, lights, world, rng)
        if bounce == s.bounces or rows.size == 0:
            break
        d = scatter(d, s.g, rng)
        again, t2, albedo = med.collide(pos, d, rng)
        rows, pos, d, beta, albedo = rows[again], pos[again] + t2[again, None] * d[again], d[again], beta[again], \
            albedo[again]
    rgba = np.concatenate([radiance, hit[:, None].astype(np.float64)], axis=1).reshape(h * w, samples, 4)
    mean = rgba.mean(axis=1)
    error = rgba.std(axis=1, ddof=1) / math.sqrt(samples) if samples > 1 else np.full_like(mean, np.inf)
    return mean.reshape(h, w, 4), error.reshape(h, w, 4)
