"""Curve walking (Knops et al. 2013 section 3.4, Figs. 9–10; target T8) and the replay of
recorded six-leg kinematics, both on the MJX body of :mod:`stickjax.mjx.replay`.

Curve walking: both middle legs are driven by angle trajectories of the three-joint leg
simulation, half a period apart; the other four legs hold a fixed posture and slide without
friction. After ``forward_steps`` forward steps the inner (left) middle leg steps backward
(turn A) or sideward (turn B, the freeze command plus the sideward FE drives) for
``turn_steps`` steps, then forward again for ``after_steps``. Both turns replay as one batch.
"""

from __future__ import annotations

import dataclasses

import jax.numpy as jnp
import numpy as np

from stickjax.mjx.body import LEGS, BodyGeometry
from stickjax.mjx.replay import ReplayOptions, ReplayResult, replay

TURNS = ("backward", "sideward")


@dataclasses.dataclass(frozen=True)
class CurveWalking:
    """Step counts and timing of the curve-walking scenario (ms)."""

    forward_steps: int = 3
    turn_steps: int = 5
    after_steps: int = 2
    transient_ms: float = 2000.0
    freeze_ns: float = 2.0
    # when the sideward command comes (a phase of stickjax.analysis.leg_measures.FREEZE_PHASES): "just after
    # retractor onset" freezes α near 102°, the angle of the paper's sideward video (S2)
    sideward_phase: str = "after_retractor_onset"

    def __post_init__(self):
        for name in ("forward_steps", "turn_steps", "after_steps"):
            if int(getattr(self, name)) < 0:
                raise ValueError(f"{name} must be >= 0, got {getattr(self, name)}")
        if self.turn_steps < 1:
            raise ValueError("turn_steps must be >= 1")
        from stickjax.analysis.leg_measures import FREEZE_PHASES

        if self.sideward_phase not in FREEZE_PHASES:
            raise ValueError(f"sideward_phase must be one of {FREEZE_PHASES}, got {self.sideward_phase!r}")


def _leg_commands(kind: str, on_ms: float, off_ms: float, setup: CurveWalking):
    from stickjax.model.leg import LegCommands

    if kind == "forward":
        return LegCommands.forward()
    if kind == "backward":
        return LegCommands.backward(on_ms, off_ms)
    if kind == "sideward":
        return LegCommands.sideward(on_ms, off_ms, setup.freeze_ns)
    raise ValueError(f"unknown leg command kind '{kind}'")


def _one_structure(commands, windows_ms: dict[str, tuple[float, float]]):
    """``commands`` with every constant channel held over a window too: the SF and SB channels
    switch at the backward turn's times, the freeze and FE drives at the sideward turn's. The
    three runs of :func:`middle_leg_angles` then have one pytree structure and one set of
    announced switch times, so they share one compiled solve (a switch with equal values
    before and after it changes nothing but where a step ends)."""
    from stickjax.model.schedules import Schedule

    def held(s: Schedule, window) -> Schedule:
        if s.times_ms.shape[0]:
            return s
        v = s.values[0]
        return Schedule(jnp.stack([v, v, v]), np.asarray(window, float))

    bw, sw = windows_ms["backward"], windows_ms["sideward"]
    return type(commands)(
        held(commands.g_sf_ns, bw),
        held(commands.g_sb_ns, bw),
        held(commands.g_freeze_ns, sw),
        held(commands.g_app5_ns, sw),
        held(commands.g_app6_ns, sw),
    )


def middle_leg_angles(model, setup: CurveWalking, frame_dt_ms: float) -> dict:
    """Simulated (α, β, γ) of both middle legs for both turns, at the replay's frame times.

    The backward command comes after ``forward_steps`` periods; the sideward command at the
    first "just after retractor onset" phase (:func:`stickjax.analysis.leg_measures.freeze_times_ms`) after
    that time, which freezes α near 102° as in the paper's sideward video (S2). Each turn lasts
    ``turn_steps`` periods from its command.

    Returns a dict with ``t_ms`` (frame times from the end of the transient), ``period_ms``,
    ``commands_ms`` (``{turn: (on, off)}``, from the end of the transient), ``right``
    ``[frame, 3]`` (forward, half a period later) and ``left_<turn>`` ``[frame, 3]``, with
    stance flags ``stance_<...>``.
    """
    from stickjax.analysis.leg_measures import freeze_times_ms, joint_periods_ms, leg_arrays
    from stickjax.solve.simulate import simulate

    t_turn = setup.transient_ms + setup.forward_steps * 520.0  # refined below from the period
    probe = simulate(model, _leg_commands("forward", 0, 0, setup), t1_ms=t_turn + 4000.0)
    arrays = leg_arrays(model, probe)
    period = joint_periods_ms(arrays, setup.transient_ms)["fti"]
    if not np.isfinite(period):
        raise ValueError("the leg does not step forward with these parameters")
    t_turn = setup.transient_ms + setup.forward_steps * period
    t_side = freeze_times_ms(arrays, t_turn - 0.5 * period)[setup.sideward_phase]
    commands = {"backward": (t_turn, t_turn + setup.turn_steps * period)}
    commands["sideward"] = (t_side, t_side + setup.turn_steps * period)
    t_end = max(off for _, off in commands.values()) + setup.after_steps * period
    frames = np.arange(setup.transient_ms, t_end, frame_dt_ms)
    out = {
        "t_ms": frames - setup.transient_ms,
        "period_ms": period,
        "commands_ms": {k: (on - setup.transient_ms, off - setup.transient_ms) for k, (on, off) in commands.items()},
    }

    def run(kind, on, off, shift_ms=0.0):
        cmd = _one_structure(_leg_commands(kind, on, off, setup), commands)
        tr = simulate(model, cmd, t1_ms=t_end + shift_ms + 1.0, save_ts_ms=frames + shift_ms)
        if not bool(tr.ok):
            raise RuntimeError(f"the {kind} leg simulation failed (result code {int(tr.result_code)})")
        a = leg_arrays(model, tr)
        return np.stack([a["thc_deg"], a["ctr_deg"], a["fti_deg"]], axis=-1), a["stance"]

    out["right"], out["stance_right"] = run("forward", 0.0, 0.0, 0.5 * period)
    for turn in TURNS:
        out[f"left_{turn}"], out[f"stance_left_{turn}"] = run(turn, *commands[turn])
    return out


def curve_walking_inputs(legs: dict, geometry: BodyGeometry) -> tuple[np.ndarray, np.ndarray]:
    """``(angles [2, frame, 6, 3], grip [2, frame, 6])`` for turns A and B: middle legs driven
    and gripping, the others fixed in ``geometry.passive_pose_deg`` and sliding."""
    n = legs["t_ms"].size
    angles = np.zeros((len(TURNS), n, 6, 3))
    grip = np.zeros((len(TURNS), n, 6))
    for i, leg in enumerate(LEGS):
        angles[:, :, i] = geometry.passive_pose_deg[geometry.pose_index(leg)]
    for b, turn in enumerate(TURNS):
        angles[b, :, LEGS.index("LM")] = legs[f"left_{turn}"]
        angles[b, :, LEGS.index("RM")] = legs["right"]
        grip[b, :, [LEGS.index("LM"), LEGS.index("RM")]] = 1.0
    return angles, grip


def _turn_window(t_ms: np.ndarray, legs: dict, turn: str) -> np.ndarray:
    """Frames from the turn command to one period after the return command (whole steps, so
    the yaw swing of each step cancels)."""
    on, off = legs["commands_ms"][turn]
    return (t_ms >= on) & (t_ms <= off + legs["period_ms"])


def _heading_and_path(result: ReplayResult, b: int, frames) -> tuple[float, float]:
    """Heading change (deg) and path length (mm) of scenario ``b`` over ``frames``."""
    x, y, h = result.x_mm[b][frames], result.y_mm[b][frames], result.heading_deg[b][frames]
    return float(h[-1] - h[0]), float(np.sum(np.hypot(np.diff(x), np.diff(y))))


def _stride_path_mm(result: ReplayResult, b: int, legs: dict, turn: str, offset_ms: float = 0.0) -> float:
    """The distance walked step by step over the turn window (mm): the body centre is taken
    once per period, at the phase of the turn command plus ``offset_ms``, and the straight
    distances between consecutive steps are summed. Unlike the arc length it leaves out the
    sway within each step (the body pivots about each stance foot in turn), as stride lengths do."""
    on, off = legs["commands_ms"][turn]
    period = legs["period_ms"]
    t_ms = result.t_s * 1000.0
    n_steps = int(round((off + period - on) / period))
    ts = np.minimum(on + offset_ms + period * np.arange(n_steps + 1), t_ms[-1])
    x = np.interp(ts, t_ms, result.x_mm[b])
    y = np.interp(ts, t_ms, result.y_mm[b])
    return float(np.sum(np.hypot(np.diff(x), np.diff(y))))


#: "Much" in the paper's three curve-walking claims, as T8 reads it.
T8_RATIO = 1.5

#: Sampling phases over which the stride path is averaged (T8 as restated 2026-12-16).
STRIDE_PHASES = 20


def _stride_path_phase_mean_mm(result: ReplayResult, b: int, legs: dict, turn: str) -> float:
    """:func:`_stride_path_mm` averaged over :data:`STRIDE_PHASES` sampling phases spread evenly
    over one step: sampling only at the command phase favours one turn (T8)."""
    offsets = legs["period_ms"] * np.arange(STRIDE_PHASES) / STRIDE_PHASES
    return float(np.mean([_stride_path_mm(result, b, legs, turn, o) for o in offsets]))


def _middle_foot_contact(result: ReplayResult, b: int, frames) -> dict:
    """Share of the frames in which each middle foot, and both at once, touch the ground."""
    lm, rm = (result.contact[b][frames][:, LEGS.index(leg)] for leg in ("LM", "RM"))
    return {
        "contact_fraction_LM": float(np.mean(lm)),
        "contact_fraction_RM": float(np.mean(rm)),
        "contact_fraction_both_middle": float(np.mean(lm & rm)),
    }


def _radius(path_mm: float, change_deg: float) -> float:
    return float(path_mm / abs(np.deg2rad(change_deg))) if abs(change_deg) > 1e-6 else float("inf")


def turn_metrics(result: ReplayResult, legs: dict) -> dict:
    """Per turn, over the turn window (from the turn command to one period after the return
    command) and over the whole replay: heading change, path length (the arc length of the
    body centre's path, 5 ms frames) and turn radius (path / |heading change in rad|), and
    the stride path (:func:`_stride_path_mm`, the distance walked step by step) with its
    radius, and the share of frames in which each middle foot and both touch the ground.

    ``T8`` (MODEL.md §8, restated 2026-12-16, "much" read as ≥ :data:`T8_RATIO`): the heading
    ratio A / B ≥ 1.5 (``backward_turns_more_sharply``); the walking distance — the stride path
    averaged over :data:`STRIDE_PHASES` sampling phases — B / A ≥ 1.5
    (``sideward_walks_farther``); and a smaller turn radius for A on that stride path
    (``backward_radius_smaller``). ``met`` needs all three. The command-phase stride path and
    the arc length are reported beside them.
    """
    t_ms = result.t_s * 1000.0
    out = {}
    for b, turn in enumerate(TURNS):
        window = _turn_window(t_ms, legs, turn)
        change, path = _heading_and_path(result, b, window)
        stride = _stride_path_mm(result, b, legs, turn)
        stride_mean = _stride_path_phase_mean_mm(result, b, legs, turn)
        whole_change, whole_path = _heading_and_path(result, b, slice(None))
        out[turn] = {
            "heading_change_deg": change,
            "path_length_mm": path,
            "turn_radius_mm": _radius(path, change),
            "stride_path_mm": stride,
            "stride_turn_radius_mm": _radius(stride, change),
            "stride_path_phase_mean_mm": stride_mean,
            "stride_turn_radius_phase_mean_mm": _radius(stride_mean, change),
            **_middle_foot_contact(result, b, window),
            "whole_run_heading_change_deg": whole_change,
            "whole_run_path_length_mm": whole_path,
            "tracking_error_deg": float(result.tracking_error_deg[b]),
            "worst_hinges_deg": dict(result.worst_hinges(b)),  # which joints strayed most
            "ok": bool(result.ok[b]),
        }
    a, s = out["backward"], out["sideward"]
    heading_ratio = abs(a["heading_change_deg"]) / max(abs(s["heading_change_deg"]), 1e-9)
    distance_ratio = s["stride_path_phase_mean_mm"] / max(a["stride_path_phase_mean_mm"], 1e-9)
    out["T8"] = {
        "heading_ratio_backward_over_sideward": heading_ratio,
        "distance_ratio_sideward_over_backward": distance_ratio,
        "backward_turns_more_sharply": bool(heading_ratio >= T8_RATIO),
        "sideward_walks_farther": bool(distance_ratio >= T8_RATIO),
        "backward_radius_smaller": bool(a["stride_turn_radius_phase_mean_mm"] < s["stride_turn_radius_phase_mean_mm"]),
        "backward_arc_radius_smaller": bool(a["turn_radius_mm"] < s["turn_radius_mm"]),
        # sampled at the command phase only, and the arc: reported beside the restated criteria
        "sideward_travels_farther": bool(s["stride_path_mm"] > a["stride_path_mm"]),
        "sideward_arc_longer": bool(s["path_length_mm"] > a["path_length_mm"]),
    }
    t8 = out["T8"]
    t8["met"] = bool(
        t8["backward_turns_more_sharply"] and t8["sideward_walks_farther"] and t8["backward_radius_smaller"]
    )
    return out


def run_curve_walking(
    model,
    setup: CurveWalking = CurveWalking(),
    geometry: BodyGeometry = BodyGeometry(),
    options: ReplayOptions = ReplayOptions(),
):
    """Simulate both middle legs, replay turns A and B as one batch; returns
    ``(result, legs, metrics)``."""
    legs = middle_leg_angles(model, setup, options.frame_dt_s * 1000.0)
    angles, grip = curve_walking_inputs(legs, geometry)
    result = replay(angles, grip, geometry, options)
    return result, legs, turn_metrics(result, legs)


def single_leg_contributions(
    model,
    setup: CurveWalking = CurveWalking(),
    geometry: BodyGeometry = BodyGeometry(),
    options: ReplayOptions = ReplayOptions(),
) -> dict:
    """Where each turn's heading change comes from: turns A and B replayed with both middle
    legs, and with only one of them stepping through the turn window (the other frozen at its
    angles at the command, not gripping), six replays in one batch.

    Returns ``{turn: {"both" | "outer_only" | "inner_only": {"heading_change_deg",
    "path_length_mm", "ok"}}}`` over the turn window of :func:`turn_metrics`.
    """
    legs = middle_leg_angles(model, setup, options.frame_dt_s * 1000.0)
    angles, grip = curve_walking_inputs(legs, geometry)
    cases, windows, batch_a, batch_g = [], [], [], []
    for b, turn in enumerate(TURNS):
        window = _turn_window(legs["t_ms"], legs, turn)
        first = int(np.argmax(window))
        for case, frozen in (("both", None), ("outer_only", "LM"), ("inner_only", "RM")):
            a, g = angles[b].copy(), grip[b].copy()
            if frozen is not None:
                i = LEGS.index(frozen)
                a[window, i] = a[first, i]
                g[window, i] = 0.0
            cases.append((turn, case))
            windows.append(window)
            batch_a.append(a)
            batch_g.append(g)
    result = replay(np.stack(batch_a), np.stack(batch_g), geometry, options)
    out: dict = {turn: {} for turn in TURNS}
    for k, ((turn, case), window) in enumerate(zip(cases, windows)):
        change, path = _heading_and_path(result, k, window)
        out[turn][case] = {"heading_change_deg": change, "path_length_mm": path, "ok": bool(result.ok[k])}
    return out


__all__ = [
    "TURNS",
    "CurveWalking",
    "curve_walking_inputs",
    "middle_leg_angles",
    "run_curve_walking",
    "single_leg_contributions",
    "turn_metrics",
]
