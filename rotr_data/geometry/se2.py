"""Angles, rotations and rigid transforms of the plane (SE(2)), numpy only.

Frames: a frame with origin ``p0`` and heading ``h`` (rad, counter-clockwise from the map's +x) maps a
map-frame point ``p`` to ``R(h)^T (p - p0)``; its inverse is the homogeneous matrix
:func:`map_from_raster_matrix`.
"""

from __future__ import annotations

from typing import Any

import numpy as np


def wrap_angle(rad: np.ndarray) -> np.ndarray:
    """Wrap angles to (-pi, pi]."""
    out = np.mod(np.asarray(rad, dtype=np.float64) + np.pi, 2.0 * np.pi) - np.pi
    out[out == -np.pi] = np.pi
    return out


def wrap_pi(a: np.ndarray | float) -> Any:
    """Wrap angles (rad) to [-pi, pi) (unlike :func:`wrap_angle`, -pi stays -pi)."""
    return (np.asarray(a) + np.pi) % (2 * np.pi) - np.pi


def unit(d: np.ndarray) -> np.ndarray:
    """Rows of d (..., 2) divided by their length (at least 1e-12)."""
    return d / np.maximum(np.hypot(d[..., 0], d[..., 1]), 1e-12)[..., None]


def frame_rotation(yaw_rad: float) -> np.ndarray:
    """2x2 matrix taking map-frame vectors to a frame rotated by ``yaw_rad`` (CCW) about z."""
    c, s = np.cos(yaw_rad), np.sin(yaw_rad)
    return np.array([[c, s], [-s, c]])


def to_frame(xy_map: np.ndarray, origin: np.ndarray, rot: np.ndarray) -> np.ndarray:
    """Map-frame points (..., 2) m -> frame with ``origin`` (map frame, m) and rotation ``rot`` (2x2), as one
    matrix product (the drawings' form; :func:`to_raster` is the elementwise one of the raster kernel)."""
    return (np.asarray(xy_map, dtype=np.float64) - origin) @ rot.T


def to_raster(x: np.ndarray, y: np.ndarray, x0: float, y0: float, cos_h: float, sin_h: float
              ) -> tuple[np.ndarray, np.ndarray]:
    """Map-frame points -> raster-frame points (m): rotate the offset from the target by -heading."""
    dx, dy = x - x0, y - y0
    return cos_h * dx + sin_h * dy, -sin_h * dx + cos_h * dy


def rotate_vec(vx: np.ndarray, vy: np.ndarray, cos_h: float, sin_h: float) -> tuple[np.ndarray, np.ndarray]:
    """Map-frame vectors (velocity, acceleration) -> raster-frame vectors."""
    return cos_h * vx + sin_h * vy, -sin_h * vx + cos_h * vy


def map_from_raster_matrix(x0: float, y0: float, heading: float) -> np.ndarray:
    """3x3 float64 homogeneous transform taking raster-frame points (m) to map-frame points (m)."""
    c, s = np.cos(heading), np.sin(heading)
    return np.array([[c, -s, x0], [s, c, y0], [0.0, 0.0, 1.0]], dtype=np.float64)


def map_from_raster_matrices(x0: np.ndarray, y0: np.ndarray, cos_h: np.ndarray, sin_h: np.ndarray) -> np.ndarray:
    """:func:`map_from_raster_matrix` of many frames (N, 3, 3), from their cosines and sines."""
    m = np.zeros((len(x0), 3, 3))
    m[:, 0, 0], m[:, 0, 1], m[:, 0, 2] = cos_h, -sin_h, x0
    m[:, 1, 0], m[:, 1, 1], m[:, 1, 2] = sin_h, cos_h, y0
    m[:, 2, 2] = 1.0
    return m


def apply_transform(m: np.ndarray, xy: np.ndarray) -> np.ndarray:
    """Apply a 3x3 homogeneous transform to points (N, 2)."""
    xy = np.asarray(xy, dtype=np.float64)
    return xy @ m[:2, :2].T + m[:2, 2]


_CW = (np.array([1, 1, -1, -1])[None, :], np.array([1, -1, -1, 1])[None, :])
_CCW = (np.array([1, -1, -1, 1])[None, :], np.array([1, 1, -1, -1])[None, :])


def box_corners(cx: np.ndarray, cy: np.ndarray, yaw: np.ndarray, length: np.ndarray, width: np.ndarray, *,
                ccw: bool = True) -> np.ndarray:
    """Corners (N, 4, 2) of oriented boxes (centre, yaw rad, length and width m), from front-left,
    counter-clockwise (``ccw``) or clockwise; same frame as the inputs."""
    cx, cy, yaw = np.atleast_1d(cx), np.atleast_1d(cy), np.atleast_1d(yaw)
    hl, hw = 0.5 * np.atleast_1d(length), 0.5 * np.atleast_1d(width)
    c, s = np.cos(yaw), np.sin(yaw)
    sl, sw = _CCW if ccw else _CW
    x = cx[:, None] + sl * (hl * c)[:, None] - sw * (hw * s)[:, None]
    y = cy[:, None] + sl * (hl * s)[:, None] + sw * (hw * c)[:, None]
    return np.stack([x, y], -1)
