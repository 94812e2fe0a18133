"""Stance odometry: the body motion that a leg kinematics implies if every stance foot stays
where it touched down (ideal grip, no slip), without any physics.

Between consecutive frames the feet in stance at both frames are fitted, in the horizontal
plane, by the rigid motion (rotation about z and translation, least squares, Kabsch) that
carries their new body-frame positions onto their old ones; composing these gives the body's
path and heading. It is the best a replay with ideal grip could do with these kinematics and
stance flags, a bound to read the physical replay against: where odometry already misses the
recorded heading or speed, no contact model will fix it.

Positions in mm, angles in deg, frames at ``dt_s``.
"""

from __future__ import annotations

import dataclasses

import numpy as np


@dataclasses.dataclass(frozen=True)
class OdometryPath:
    """The integrated body path (frame 0 at the origin, heading 0 = the body's x axis)."""

    t_s: np.ndarray
    x_mm: np.ndarray
    y_mm: np.ndarray
    heading_deg: np.ndarray
    feet_used: np.ndarray  # stance feet in each frame step (fewer than 2: the body stood still)

    def heading_change_deg(self) -> float:
        return float(self.heading_deg[-1] - self.heading_deg[0])

    def mean_speed_mm_s(self) -> float:
        dist = np.sum(np.hypot(np.diff(self.x_mm), np.diff(self.y_mm)))
        return float(dist / (self.t_s[-1] - self.t_s[0]))


def _planar_fit(new_xy: np.ndarray, old_xy: np.ndarray) -> tuple[float, np.ndarray]:
    """Rotation angle (rad) and translation with ``R·new + d ≈ old`` (least squares)."""
    cn, co = new_xy.mean(axis=0), old_xy.mean(axis=0)
    a, b = new_xy - cn, old_xy - co
    angle = np.arctan2(np.sum(a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0]), np.sum(a[:, 0] * b[:, 0] + a[:, 1] * b[:, 1]))
    c, s = np.cos(angle), np.sin(angle)
    rot = np.array([[c, -s], [s, c]])
    return float(angle), co - rot @ cn


def stance_odometry(feet_body_mm: np.ndarray, stance: np.ndarray, dt_s: float) -> OdometryPath:
    """Body path from the feet's body-frame positions ``[frame, leg, 3]`` (mm) and stance
    flags ``[frame, leg]`` (module docstring).

    Raises:
        ValueError: mismatched shapes or non-finite positions.
    """
    p = np.asarray(feet_body_mm, float)
    st = np.asarray(stance, bool)
    if p.ndim != 3 or p.shape[2] != 3 or st.shape != p.shape[:2]:
        raise ValueError(f"feet_body_mm must be [frame, leg, 3] and stance [frame, leg]; got {p.shape}, {st.shape}")
    if not np.all(np.isfinite(p)):
        raise ValueError("feet_body_mm contains NaN or inf")
    n = p.shape[0]
    heading = np.zeros(n)
    pos = np.zeros((n, 2))
    used = np.zeros(n - 1, int)
    for i in range(n - 1):
        both = st[i] & st[i + 1]
        used[i] = int(both.sum())
        if used[i] < 2:
            heading[i + 1], pos[i + 1] = heading[i], pos[i]
            continue
        # body(i+1) in body(i)'s frame: the motion carrying the new foot positions onto the old
        angle, d = _planar_fit(p[i + 1, both, :2], p[i, both, :2])
        c, s = np.cos(heading[i]), np.sin(heading[i])
        pos[i + 1] = pos[i] + np.array([[c, -s], [s, c]]) @ d
        heading[i + 1] = heading[i] + angle
    return OdometryPath(np.arange(n) * dt_s, pos[:, 0], pos[:, 1], np.rad2deg(heading), used)


__all__ = ["OdometryPath", "stance_odometry"]
