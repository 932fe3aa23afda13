"""Camera placement that frames a volume (bpy-free)."""

import math

import numpy as np


def box_corners(index_to_world, shape):
    """World positions of the 8 corners of the voxel-cell box [-0.5, n - 0.5]."""
    lo = np.full(3, -0.5)
    hi = np.asarray(shape, dtype=np.float64) - 0.5
    corners = np.array([[hi[0] if i & 1 else lo[0], hi[1] if i & 2 else lo[1], hi[2] if i & 4 else lo[2], 1.0]
                        for i in range(8)])
    return (corners @ np.asarray(index_to_world).T)[:, :3]


def fit_distance(radius, fov_deg, aspect=1.0):
    """Distance at which a sphere of `radius` fits the frame of a camera whose field of view fov_deg
    spans the frame's longer side (Blender's sensor fit 'AUTO'); aspect is width / height. The
    sphere must fit the narrower side, whose half-angle is atan(tan(fov / 2) / long-to-short ratio)."""
    ratio = max(aspect, 1.0 / aspect)
    half_narrow = math.atan(math.tan(math.radians(fov_deg) / 2) / ratio)
    return radius / math.sin(half_narrow)


def orbit_camera(corners, azimuth_deg, elevation_deg, fov_deg, margin=1.05, aspect=1.0):
    """Camera location, look-at matrix (camera to world) and clip range framing the corners.

    Azimuth 0 looks from -Y (Blender's front view), 90 from +X; elevation lifts toward +Z.
    The bounding sphere of the corners (times margin) fits inside the frame at this aspect.
    """
    corners = np.asarray(corners, dtype=np.float64)
    centre = (corners.min(axis=0) + corners.max(axis=0)) / 2
    radius = float(np.linalg.norm(corners - centre, axis=1).max()) * margin
    az, el = math.radians(azimuth_deg), math.radians(elevation_deg)
    direction = np.array([math.sin(az) * math.cos(el), -math.cos(az) * math.cos(el), math.sin(el)])
    distance = fit_distance(radius, fov_deg, aspect)
    location = centre + distance * direction
    forward = -direction
    up_hint = np.array([0.0, 0.0, 1.0]) if abs(direction[2]) < 0.999 else np.array([0.0, 1.0, 0.0])
    right = np.cross(forward, up_hint)
    right /= np.linalg.norm(right)
    up = np.cross(right, forward)
    cam_to_world = np.eye(4)
    cam_to_world[:3, 0], cam_to_world[:3, 1], cam_to_world[:3, 2] = right, up, -forward
    cam_to_world[:3, 3] = location
    clip = (max(distance - radius, distance * 1e-3), distance + radius)
    return location, cam_to_world, clip
