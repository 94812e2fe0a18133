"""The replay job behind ``stickjax replay`` (:func:`run_replay`, exported by
:mod:`stickjax.app.jobs`): curve walking (T8) or the replay of a recorded six-leg walk."""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from stickjax.app.records import versions, write_json
from stickjax.io.job_files import ReplayJob, load_replay_job


@dataclasses.dataclass
class ReplayRecord:
    """A replay: ``summary`` (``summary.json``), the ``ReplayResult``, and what the figures
    need (the middle legs' runs for curve walking, the trial for a recorded replay)."""

    job: ReplayJob
    summary: dict[str, Any]
    result: Any
    legs: dict[str, Any] | None = None
    trial: Any = None

    def write(self, folder: Path, figures: bool = True, log: Callable[[str], None] | None = None) -> None:
        r = self.result
        np.savez_compressed(
            folder / "replay.npz",
            t_s=r.t_s,
            x_mm=r.x_mm,
            y_mm=r.y_mm,
            height_mm=r.height_mm,
            heading_deg=r.heading_deg,
            contact=r.contact,
        )
        if figures:
            self._figures(folder, log)
        write_json(folder / "summary.json", self.summary)

    def _figures(self, folder: Path, log: Callable[[str], None] | None) -> None:
        from stickjax.app.plotting import body_paths_figure, frame_strip_figure, replay_animation

        job, r = self.job, self.result
        if job.kind != "curve_walking":
            name = self.trial.name
            body_paths_figure(r, [f"replay of {name}"], folder / "paths.png", f"Recorded kinematics replayed: {name}")
            return
        from stickjax.mjx.curve_walking import TURNS, curve_walking_inputs

        assert self.legs is not None
        angles, _ = curve_walking_inputs(self.legs, job.geometry)
        labels = [f"turn {'AB'[i]}: inner leg {t}" for i, t in enumerate(TURNS)]
        title = "Curve walking (cf. Knops et al. 2013 Fig. 10)"
        body_paths_figure(r, labels, folder / "paths.png", title, step_period_s=self.legs["period_ms"] / 1000.0)
        renderer = frame_strip_figure(r, angles, job.geometry, labels, folder / "frames.png")
        self.summary["frames_renderer"] = renderer
        if renderer == "matplotlib" and log is not None:
            log("stickjax: frames.png drawn with matplotlib (no OpenGL context for MuJoCo)")
        replay_animation(r, angles, job.geometry, labels, folder / "turns.gif")


def run_replay(
    job: ReplayJob, *, data: str | Path | None = None, log: Callable[[str], None] | None = None
) -> ReplayRecord:
    """Run a replay job. ``data`` overrides the job's data root (recorded replays).

    Raises:
        ImportError: MuJoCo MJX is not installed (``pip install 'stickjax[mjx]'``).
        DataError: the recorded trial is missing or malformed.
    """
    from stickjax.io.params import load_params
    from stickjax.mjx.replay import import_mujoco

    import_mujoco()
    t0 = time.perf_counter()
    summary: dict[str, Any] = {"job": job.name, "kind": job.kind, "config": {"path": job.path, **job.resolved}}
    legs = trial = None
    if job.kind == "curve_walking":
        from stickjax.mjx.curve_walking import run_curve_walking

        assert job.params_path is not None
        model, _ = load_params(job.params_path, "leg")
        if log:
            log(f"stickjax: {job.name}: simulating both middle legs, then replaying turns A and B")
        result, legs, metrics = run_curve_walking(model, job.walking, job.geometry, job.options)
        summary["metrics"] = metrics
        summary["period_ms"] = legs["period_ms"]
        summary["turn_commands_ms_after_transient"] = legs["commands_ms"]
    elif job.animal is not None:
        result, trial, summary["metrics"] = _replay_on_the_animal(job, data, log)
    else:
        from stickjax.mjx.recorded_walking import load_six_legs, replay_recorded

        assert job.trial is not None
        trial = load_six_legs(job.trial, data or job.data_root, job.geometry)
        if log:
            log(f"stickjax: {job.name}: replaying {trial.name} ({trial.t_s[-1]:.1f} s, six legs)")
        result, summary["metrics"] = replay_recorded(trial, job.geometry)
    message = not_ok_message(result)
    if message and log:
        log(message)
    summary["wall_time_s"] = time.perf_counter() - t0
    summary["versions"] = versions()
    return ReplayRecord(job, summary, result, legs, trial)


def not_ok_message(result: Any) -> str | None:
    """What to tell the user of a replay with scenarios that are not ``ok`` (diverged, or a
    hinge strayed past the replay's bound): each one with the hinge that strayed farthest
    (:meth:`stickjax.mjx.replay.ReplayResult.worst_hinges`); ``None`` where all are ``ok``."""
    if bool(np.all(result.ok)):
        return None
    parts = []
    for i in result.failed:
        worst = result.worst_hinges(i, 1)
        parts.append(f"{i} (worst hinge {worst[0][0]}, {worst[0][1]:.1f}°)" if worst else str(i))
    return (
        "stickjax: replay not ok (diverged, or a hinge strayed too far) for scenario "
        + ", ".join(parts)
        + "; ok = false in summary.json"
    )


def _replay_on_the_animal(job: ReplayJob, data, log):
    """A recorded trial on the animal's body measured on ``job.animal_body_trial``'s .mat file,
    with ``job.animal``'s tarsus and grip; returns the result, the trial and its T11 report."""
    from stickjax.io.recordings import data_root
    from stickjax.mjx.animal_replay import measured_body, replay_on_animal, replay_report
    from stickjax.mjx.recorded_walking import load_six_legs

    assert job.trial is not None and job.animal_body_trial is not None
    root = data_root(data or job.data_root)
    body, posture = measured_body(root, job.animal_body_trial, job.animal.foot_radius_mm)
    trial = load_six_legs(job.trial, root)
    if log:
        log(
            f"stickjax: {job.name}: replaying {trial.name} ({trial.t_s[-1]:.1f} s) on the body of {job.animal_body_trial}"
        )
    result = replay_on_animal(trial, body, posture, job.animal)
    return result, trial, replay_report(result, trial)


def foot_variant(spec: str) -> Any:
    """The body options a study names on its command line: ``"none"``, ``"rigid:-60"`` or
    ``"compliant:-60"`` (a tarsus and its angle in degrees, the rest as
    ``AnimalModelOptions``' defaults, no adhesion), or a replay job file (``*.toml``), whose
    ``[animal]`` table gives every setting (``configs/replay_recorded.toml``: the chosen grip).
    Returns a :class:`stickjax.mjx.animal_mjcf.AnimalModelOptions`.

    Raises:
        ValueError: an unknown tarsus, a malformed angle, or a job file without ``[animal]``.
    """
    from stickjax.mjx.animal_mjcf import AnimalModelOptions

    if spec.endswith(".toml"):
        job = load_replay_job(spec)
        if job.animal is None:
            raise ValueError(f"{spec}: the replay job has no [animal] table (it replays the reconstructed body)")
        return job.animal
    kind, _, angle = spec.partition(":")
    if kind not in ("none", "rigid", "compliant"):
        raise ValueError(f"unknown foot variant {spec!r}: none, rigid:ANGLE, compliant:ANGLE or a replay job .toml")
    try:
        angle_deg = float(angle) if angle else AnimalModelOptions.tarsus_angle_deg
    except ValueError as err:
        raise ValueError(f"foot variant {spec!r}: {err}") from err
    return AnimalModelOptions(tarsus=kind, tarsus_angle_deg=angle_deg)


__all__ = ["foot_variant", "not_ok_message", "ReplayRecord", "run_replay"]
