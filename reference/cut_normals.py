"""Consistent clipping (Weiskopf, Engel and Ertl, 2003): where a cut carves tissue, the samples next to
it are shaded with the cut's own normal instead of the data's gradient, which in homogeneous, noisy
tissue points anywhere (the wall of a hole reads as salt-and-pepper noise). The numpy twin of
gpu_shaders/cut_normals.glsl. bpy-free.

The cuts: the 3D envelope's surface (its baked field's 0-crossing of F - threshold: distance
|F - threshold| / |grad F| to first order, normal grad F, the field's gradient by central differences one
field texel apart, as the classification reads the same texture), the 2D envelope's (a generalised
cylinder along the view: the screen field's analytic uv gradient lifted into the world through the
camera's projection, perpendicular to the ray) and the cutters' surfaces (closed form,
reference/cutters.py surface_distance). The envelopes count where the two regions' styles differ (where
they are the same there is no cut: the same tissue goes on), HIDE cutters always, INSIDE cutters where
the styles differ. Each can be switched off: the volume's envelope_consistent_normals, a cutter's
use_cut_normal.

A shaded sample at distance d (world units) from the nearest cut takes the cut's normal within
LAYER_VOXELS voxel edges (w) of it and blends into the gradient's normal over the next w:
weight = 1 - smoothstep(w, 2 w, d), normal = normalize(mix(gradient's, cut's, weight)), both turned
towards the viewer first (the shading is two-sided). Only samples that are drawn are shaded, so only
the side of the cut whose style draws takes it."""

from dataclasses import dataclass

import numpy as np

from . import cutters as cutter_twin

LAYER_VOXELS = 2.0      # w: the layer's width, in the volume's smallest voxel edges


def layer_width(index_to_world):
    """w in world units: LAYER_VOXELS of the volume's smallest voxel edge."""
    return LAYER_VOXELS * float(np.linalg.norm(np.asarray(index_to_world, np.float64)[:3, :3], axis=0).min())


def styles_cut(outside, inside):
    """Whether the envelopes' (and INSIDE cutters') surface is a cut: the two regions are drawn differently."""
    return outside != inside


def cutter_counts(cutter, region_cut):
    """Whether a cutter's surface takes part: its use_cut_normal, and a HIDE cutter always, an INSIDE one
    where the regions' styles differ."""
    return bool(getattr(cutter, "cut_normal", True)) and (cutter.action == "HIDE" or region_cut)


def smoothstep(e0, e1, x):
    t = np.clip((x - e0) / (e1 - e0), 0.0, 1.0)
    return t * t * (3.0 - 2.0 * t)


def _nearer(d, n, d_new, n_new):
    closer = d_new < d
    return np.where(closer, d_new, d), np.where(closer[:, None], n_new, n)


def field_distance(field_at, threshold, texel, p, world_to_index, width):
    """(d, n) of the 3D envelope's surface at index positions p (m, 3): |F - threshold| / |grad F| in
    world units where that is under 2 w (inf elsewhere), and grad F's unit world direction; texel: one
    field texel in voxels along each axis (the central differences' half step)."""
    value = field_at(p) - threshold
    g = np.stack([(field_at(p + e * texel[a]) - field_at(p - e * texel[a])) / (2.0 * texel[a])
                  for a, e in enumerate(np.eye(3))], -1)
    gw = g @ np.asarray(world_to_index, np.float64)[:3, :3]
    length = np.linalg.norm(gw, axis=-1)
    near = np.abs(value) < 2.0 * width * length
    d = np.where(near, np.abs(value) / np.maximum(length, 1e-30), np.inf)
    return d, gw / np.maximum(length, 1e-30)[:, None]


def screen_gradient(screen, world):
    """The screen field minus its threshold at world points (m, 3) projected into the scene camera's
    frame, and its world gradient (m, 3) (zero behind the camera)."""
    vp = np.asarray(screen.camera_view_proj, np.float64)
    clip = np.concatenate([world, np.ones((len(world), 1))], -1) @ vp.T
    w = clip[:, 3]
    safe = np.where(np.abs(w) > 1e-30, w, 1e-30)
    uv = clip[:, :2] / safe[:, None] * 0.5 + 0.5
    value = np.zeros(len(world))
    grad_uv = np.zeros((len(world), 2))
    for u, v, radius, strength in screen.strokes:
        d2 = (uv - (u, v)) * (screen.aspect, 1.0)
        d = 1.0 - np.sum(d2 * d2, -1) / (radius * radius)
        inside = d > 0
        value += np.where(inside, strength * d ** 3, 0.0)
        scale = np.where(inside, -6.0 * strength * d * d / (radius * radius), 0.0)
        grad_uv += scale[:, None] * d2 * (screen.aspect, 1.0)
    # d uv / d world: 0.5 (row_a w - clip_a row_3) / w^2
    jac = [0.5 * (vp[a, :3][None, :] * safe[:, None] - clip[:, a:a + 1] * vp[3, :3][None, :]) / (safe * safe)[:, None]
           for a in (0, 1)]
    grad = grad_uv[:, :1] * jac[0] + grad_uv[:, 1:] * jac[1]
    front = w > 0
    return value - screen.threshold, np.where(front[:, None], grad, 0.0)


def screen_distance(screen, world, width):
    """(d, n) of the 2D envelope's wall at world points: |S| / |grad S| where under 2 w, else inf."""
    value, grad = screen_gradient(screen, world)
    length = np.linalg.norm(grad, axis=-1)
    near = np.abs(value) < 2.0 * width * length
    d = np.where(near, np.abs(value) / np.maximum(length, 1e-30), np.inf)
    return d, grad / np.maximum(length, 1e-30)[:, None]


@dataclass
class CutGeometry:
    """The cuts whose normals a volume's shaded samples take (the shader's frame.cut_normals and the
    cutters flagged in cutter_cap.w)."""
    width: float                        # w, world units
    world_to_index: np.ndarray
    field_at: object = None             # the 3D envelope's field lookup (index positions), where it cuts
    threshold: float = 0.0
    texel: np.ndarray = None            # one field texel in voxels
    screen: object = None               # reference.mida.ScreenInput, where the 2D envelope cuts
    cutters: tuple = ()                 # reference.cutters.Cutter whose surfaces count

    @property
    def empty(self):
        return self.field_at is None and self.screen is None and not self.cutters

    def nearest(self, p, world):
        """(d, n): the distance (world units, inf beyond 2 w) and unit world normal of the nearest cut."""
        m = len(p)
        d, n = np.full(m, np.inf), np.zeros((m, 3))
        in_screen = np.zeros(m, bool)
        if self.screen is not None and len(self.screen.strokes):
            value, _ = screen_gradient(self.screen, world)
            in_screen = value > 0
            d, n = _nearer(d, n, *screen_distance(self.screen, world, self.width))
        if self.field_at is not None:       # not a cut where the 2D envelope holds the ray
            fd, fn = field_distance(self.field_at, self.threshold, self.texel, p, self.world_to_index, self.width)
            d, n = _nearer(d, n, np.where(in_screen, np.inf, fd), fn)
        for c in self.cutters:
            cd, cn = cutter_twin.surface_distance(c, world)
            d, n = _nearer(d, n, np.where(cd < 2.0 * self.width, cd, np.inf), cn)
        return d, n

    def blend(self, p, world, direction, normal):
        """The shading normals (m, 3) of samples at index positions p, world points world, on rays of
        direction, whose gradient's normals are normal: the cut's within w, blended over the next w."""
        d, n_cut = self.nearest(p, world)
        weight = 1.0 - smoothstep(self.width, 2.0 * self.width, d)
        v = -np.asarray(direction, np.float64)
        towards = lambda n: np.where(np.sum(n * v, -1, keepdims=True) < 0, -n, n)    # noqa: E731
        mixed = towards(normal) * (1.0 - weight)[:, None] + towards(n_cut) * weight[:, None]
        length = np.linalg.norm(mixed, axis=-1, keepdims=True)
        blended = mixed / np.maximum(length, 1e-30)
        return np.where((weight[:, None] > 0.0) & (length > 1e-20), blended, normal)


def geometry(index_to_world, outside, inside, consistent, field_at=None, threshold=0.0, texel=None, screen=None,
             cutters=()):
    """The CutGeometry of a volume's frame, or None where nothing cuts: field_at (the baked envelope
    field's lookup at index positions) with its threshold and one field texel in voxels, the ScreenInput,
    the cutters."""
    region_cut = consistent and styles_cut(outside, inside)
    world_to_index = np.linalg.inv(np.asarray(index_to_world, np.float64))
    geo = CutGeometry(layer_width(index_to_world), world_to_index,
                      cutters=tuple(c for c in cutters if cutter_counts(c, region_cut)))
    if region_cut and field_at is not None and threshold > 0.0:
        geo.field_at, geo.threshold, geo.texel = field_at, float(threshold), np.asarray(texel, np.float64)
    if region_cut and screen is not None and len(screen.strokes):
        geo.screen = screen
    return None if geo.empty else geo
