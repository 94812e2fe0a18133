"""Replay of recorded six-leg kinematics (Theunissen, Bekemeier & Dürr 2015, flat trials of
``../shared/data/carausius-durr``) on the MJX body, compared with the recorded body motion.

All six legs follow their recorded ThC, CTr and FTi angles at 200 Hz (mapped by
:func:`stickjax.mjx.body.recorded_to_model`); a foot grips while the gait file marks it in stance
and slides otherwise. The simulated body speed and heading are compared with the recorded
velocity and direction files. The body has no supination hinge and fixed, reconstructed
proportions, so the comparison measures how much of the animal's motion this kinematic chain
explains, not a fit.
"""

from __future__ import annotations

import dataclasses
import os

import numpy as np

from stickjax.io import recordings as d
from stickjax.mjx.body import JOINTS, LEGS, BodyGeometry, recorded_to_model
from stickjax.mjx.replay import ReplayOptions, ReplayResult, replay

FRAME_DT_S = 0.005  # 200 Hz


@dataclasses.dataclass(frozen=True)
class SixLegTrial:
    """A recorded flat trial in model conventions (shapes ``[frame, 6]`` in LEGS order)."""

    name: str
    t_s: np.ndarray
    angles_deg: np.ndarray  # [frame, 6, 3]: α, β, γ
    stance: np.ndarray
    speed_mm_s: np.ndarray  # [frame], NaN where not recorded
    heading_deg: np.ndarray  # [frame], metathorax yaw
    raw: dict  # {"ThC": [frame, 6], "CTr": ..., "FTi": ...} as recorded, with "sup" where the file has it


def load_six_legs(
    trial: str, root: str | os.PathLike | None = None, geometry: BodyGeometry = BodyGeometry()
) -> SixLegTrial:
    """All joint angles, stance flags, speed and heading of one flat trial.

    Raises:
        DataError: a file or column is missing or malformed (names the file and column).
    """
    angles_path = d.trial_path(trial, root)
    stem = angles_path.with_suffix("").name
    base = angles_path.parent
    header, body = d.read_columns(angles_path)
    raw = {
        joint: np.stack(
            [
                d.fill_nan_gaps(d.column(angles_path, header, body, f"{leg}_{joint}"), angles_path, f"{leg}_{joint}")
                for leg in LEGS
            ],
            axis=1,
        )
        for joint in ("ThC", "sup", "CTr", "FTi")
        if joint != "sup" or any(f"{leg}_sup" in header for leg in LEGS)  # supination: the animal's body only
    }
    n = raw["ThC"].shape[0]

    def side_file(suffix: str, columns: list[str]) -> list[np.ndarray]:
        path = base / f"{stem}_{suffix}.csv"
        h, b = d.read_columns(path)
        if len(b) != n:
            raise d.DataError(f"{path}: {len(b)} rows, the angle file has {n}")
        return [d.column(path, h, b, c) for c in columns]

    stance = np.stack(side_file("gait", list(LEGS)), axis=1)
    if not np.all(np.isin(stance[~np.isnan(stance)], (0.0, 1.0))):
        raise d.DataError(f"{base / (stem + '_gait.csv')}: stance flags must be 0 or 1")
    (speed,) = side_file("vel", ["vel"])
    (heading,) = side_file("direction", ["direction"])
    alpha, beta, gamma = recorded_to_model(raw["ThC"], raw["CTr"], raw["FTi"], geometry)
    return SixLegTrial(
        name=stem,
        t_s=np.arange(n) * FRAME_DT_S,
        angles_deg=np.stack([alpha, beta, gamma], axis=-1),
        stance=np.nan_to_num(stance).astype(np.int8),
        speed_mm_s=speed,
        heading_deg=heading,
        raw=raw,
    )


def compare_with_recording(result: ReplayResult, trial: SixLegTrial) -> dict:
    """Ratio of mean speeds (simulated / recorded) and the heading error (deg)."""
    dt = FRAME_DT_S
    sim_speed = np.hypot(np.gradient(result.x_mm[0], dt), np.gradient(result.y_mm[0], dt))
    rec_speed = trial.speed_mm_s
    keep = np.isfinite(rec_speed)
    rec_heading = np.unwrap(np.deg2rad(trial.heading_deg[np.isfinite(trial.heading_deg)]))
    rec_change = float(np.rad2deg(rec_heading[-1] - rec_heading[0]))
    sim_change = float(result.heading_deg[0, -1])
    # direction of travel of the simulated body against the recorded heading change
    err = np.rad2deg(np.unwrap(np.deg2rad(result.heading_deg[0]))) - np.rad2deg(
        np.interp(np.arange(trial.t_s.size), np.flatnonzero(np.isfinite(trial.heading_deg)), rec_heading)
        - rec_heading[0]
    )
    return {
        "trial": trial.name,
        "duration_s": float(trial.t_s[-1]),
        "sim_mean_speed_mm_s": float(np.mean(sim_speed[keep])),
        "recorded_mean_speed_mm_s": float(np.mean(rec_speed[keep])),
        "speed_ratio": float(np.mean(sim_speed[keep]) / np.mean(rec_speed[keep])),
        "sim_heading_change_deg": sim_change,
        "recorded_heading_change_deg": rec_change,
        "heading_change_error_deg": sim_change - rec_change,
        "heading_error_mean_abs_deg": float(np.mean(np.abs(err))),
        "sim_path_length_mm": float(result.path_length_mm()[0]),
        "recorded_path_length_mm": float(np.sum(rec_speed[keep]) * dt),
        "tracking_error_deg": float(result.tracking_error_deg[0]),
        "worst_hinges_deg": dict(result.worst_hinges(0)),
        "ok": bool(result.ok[0]),
    }


def replay_recorded(trial: SixLegTrial, geometry: BodyGeometry = BodyGeometry()) -> tuple[ReplayResult, dict]:
    """Replay one recorded trial (200 Hz frames, 1 ms engine steps); returns the result and
    :func:`compare_with_recording`."""
    options = ReplayOptions(timestep_s=0.001, substeps=5)
    result = replay(trial.angles_deg[None], trial.stance[None].astype(float), geometry, options)
    return result, compare_with_recording(result, trial)


__all__ = ["JOINTS", "SixLegTrial", "compare_with_recording", "load_six_legs", "replay_recorded"]
