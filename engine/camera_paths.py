"""Camera paths for fly-throughs and the easing of keyframed sweeps (bpy-free).

A path is a list of camera-to-world 4x4 matrices, one per frame (Blender's camera
convention: the camera looks along its -Z, +Y is up). The operators keyframe these
matrices frame by frame, so every frame is exactly the computed camera.

Framing: the points to frame (the visible content's framing.extent_points, or a
box's corners) stay inside the frame at every azimuth of the orbit
(framing.orbit_distance), so the subject stays whole and centred at any aspect
ratio and the distance is the same all the way round.
"""

import math

import numpy as np

from . import framing

EASINGS = ("LINEAR", "EASE_IN", "EASE_OUT", "EASE_IN_OUT")


def ease(u, kind="LINEAR"):
    """Map progress u in [0, 1] to eased progress in [0, 1] (cubic ease in / out / both)."""
    u = float(np.clip(u, 0.0, 1.0))
    if kind == "LINEAR":
        return u
    if kind == "EASE_IN":
        return u ** 3
    if kind == "EASE_OUT":
        return 1.0 - (1.0 - u) ** 3
    if kind == "EASE_IN_OUT":
        return u * u * (3.0 - 2.0 * u)
    raise ValueError(f"unknown easing {kind!r}; one of {', '.join(EASINGS)}")


def progress(frames, kind="LINEAR", closed=False):
    """Eased progress of each of `frames` frames: 0 at the first, 1 at the last; closed=True
    (a loop such as a full turntable) stops one step short of 1, so the first frame is not
    repeated when the animation plays in a loop."""
    if frames < 1:
        raise ValueError("a path needs at least one frame")
    if frames == 1:
        return [0.0]
    steps = frames if closed else frames - 1
    return [ease(i / steps, kind) for i in range(frames)]


def look_at(location, target, up=(0.0, 0.0, 1.0)):
    """Camera-to-world matrix at location looking at target, with up as close to `up` as possible."""
    location = np.asarray(location, np.float64)
    forward = np.asarray(target, np.float64) - location
    length = np.linalg.norm(forward)
    if length < 1e-12:
        raise ValueError("the camera is at its target")
    forward /= length
    up = np.asarray(up, np.float64)
    if abs(forward @ up) > 0.999:       # looking straight up or down: any horizontal up will do
        up = np.array([0.0, 1.0, 0.0])
    right = np.cross(forward, up)
    right /= np.linalg.norm(right)
    true_up = np.cross(right, forward)
    matrix = np.eye(4)
    matrix[:3, 0], matrix[:3, 1], matrix[:3, 2], matrix[:3, 3] = right, true_up, -forward, location
    return matrix


def orbit_direction(azimuth_deg, elevation_deg):
    """Unit vector from the centre to the camera (framing.orbit_camera's convention: azimuth 0 from
    -Y, 90 from +X, counter-clockwise seen from above as it grows; elevation toward +Z)."""
    az, el = math.radians(azimuth_deg), math.radians(elevation_deg)
    return np.array([math.sin(az) * math.cos(el), -math.cos(az) * math.cos(el), math.sin(el)])


def bounding_sphere(corners):
    corners = np.asarray(corners, np.float64)
    centre = (corners.min(axis=0) + corners.max(axis=0)) / 2
    return centre, float(np.linalg.norm(corners - centre, axis=1).max())


def turntable(corners, frames, elevation_deg=15.0, start_deg=0.0, clockwise=False, fov_deg=30.0,
              aspect=1.0, margin=1.05, easing="LINEAR", turns=1.0):
    """One (or `turns`) full circle(s) around the points' box centre, at the least distance that keeps
    them inside the frame in each of its frames (corners: the points to frame)."""
    centre = framing.box_centre(corners)
    sign = -1.0 if clockwise else 1.0
    closed = abs(turns - round(turns)) < 1e-9
    azimuths = [start_deg + sign * 360.0 * turns * u for u in progress(frames, easing, closed=closed)]
    distance = framing.orbit_distance(corners, centre, elevation_deg, azimuths,
                                      *framing.frame_tangents(fov_deg, aspect), margin)
    return [look_at(centre + distance * orbit_direction(azimuth, elevation_deg), centre) for azimuth in azimuths]


def start_distance(corners, start_deg, elevation_deg, fov_deg=30.0, aspect=1.0, margin=1.05):
    """The distance from the points' box centre at which the view from start_deg frames them whole
    (orbit_dolly's first frame)."""
    return framing.orbit_distance(corners, framing.box_centre(corners), elevation_deg, [start_deg],
                                  *framing.frame_tangents(fov_deg, aspect), margin)


def orbit_dolly(corners, target, frames, start_deg=0.0, orbit_deg=90.0, elevation_deg=15.0, end_distance=None,
                fov_deg=30.0, aspect=1.0, margin=1.05, easing="EASE_IN_OUT"):
    """From the framing view of the points (corners: the visible content or a box), orbit by orbit_deg
    while dollying in to end_distance from target (default: a fifth of the start distance), looking
    from their box centre to target. The distance shrinks geometrically, so the approach reads as
    even speed on screen."""
    centre = framing.box_centre(corners)
    start = start_distance(corners, start_deg, elevation_deg, fov_deg, aspect, margin)
    end = start / 5.0 if end_distance is None else float(end_distance)
    if end <= 0.0:
        raise ValueError("the end distance must be above 0")
    target = np.asarray(target, np.float64)
    path = []
    for u in progress(frames, easing):
        look = centre + (target - centre) * u
        distance = start * (end / start) ** u
        path.append(look_at(look + distance * orbit_direction(start_deg + orbit_deg * u, elevation_deg), look))
    return path


def arc_length_points(points, fractions):
    """Points at the given fractions (0..1) of a polyline's length, exactly on the polyline."""
    points = np.asarray(points, np.float64)
    if len(points) < 2:
        raise ValueError("the curve needs at least two points")
    lengths = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(points, axis=0), axis=1))])
    if lengths[-1] <= 0.0:
        raise ValueError("the curve has no length")
    wanted = np.clip(np.asarray(fractions, np.float64), 0.0, 1.0) * lengths[-1]
    return np.column_stack([np.interp(wanted, lengths, points[:, axis]) for axis in range(3)])


def follow_curve(points, frames, target=None, easing="LINEAR", look_ahead=0.02):
    """Along a polyline (the evaluated curve) at even speed, eased; looking at target, or along the
    path (at the point look_ahead of the length ahead; behind, reversed, at the end) when target is None."""
    path = []
    for u in progress(frames, easing):
        location, ahead, behind = arc_length_points(points, [u, u + look_ahead, u - look_ahead])
        if target is not None:
            aim = np.asarray(target, np.float64)
        else:
            aim = ahead if u + look_ahead <= 1.0 else 2 * location - behind
        path.append(look_at(location, aim))
    return path


def clip_range(path, corners):
    """One near/far clip range for the whole path that keeps the box between the planes: near
    a small fraction of the closest approach (the camera may enter the box), far past its far side."""
    centre, radius = bounding_sphere(corners)
    distances = [float(np.linalg.norm(m[:3, 3] - centre)) for m in path]
    near = max(min(distances) - radius, radius * 1e-3, 1e-6)
    far = max(distances) + radius
    return near, far * 1.01
