"""Batched kinematic replay of six-legged stepping on MuJoCo MJX (Knops et al. 2013 Figs. 9–10).

Joint-angle trajectories go in; the body's trajectory (x, y, heading, height) and the foot
contacts come out. The engine moves only the free body: every hinge is held at its prescribed
angle by a joint equality constraint whose target changes each substep (linear interpolation
between frames), and :class:`ReplayResult` reports how far the engine let the angles stray.
Each foot's friction is set per frame (``grip``): a gripping foot has the body's
``grip_friction``, any other foot slides without friction, as in the paper. A gripping foot
that touches the ground may also be pulled onto it (``adhesion_mN``, the tarsal pads'
attachment; MJX has no ``adhesion`` actuator, whose body transmission it does not support, so
the pull is an applied force on the foot's body, switched by the same grip flag). Friction and
adhesion may differ between the scenarios of one batch, so a sweep over them compiles once.
Many scenarios run at once under ``vmap`` (a ``jit``-ed ``lax.scan`` over a window of frames,
:mod:`stickjax.mjx.replay_engine`).

MuJoCo is optional: ``pip install 'stickjax[mjx]'``. ``import stickjax`` never imports it.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from stickjax.mjx.body import BodyGeometry
from stickjax.mjx.replay_engine import (
    CPU_CHUNK,
    CPU_WINDOW,
    HINGE_NAMES,
    INSTALL_HINT,
    ReplayBody,
    ReplayOptions,
    compiled_replay,
    hinge_qpos_addresses,
    import_mujoco,
)


@dataclasses.dataclass
class ReplayResult:
    """Body trajectories of a batch (NumPy, shapes ``[batch, frame]`` unless noted).

    Attributes:
        t_s: frame times (s), shape ``[frame]``.
        x_mm, y_mm, height_mm: thorax centre (the middle of the thorax capsule, the "center of
            the body" of the paper's Fig. 10).
        heading_deg: yaw of the thorax, unwrapped, 0 = the start direction (+x), positive = left.
        contact: ``[batch, frame, 6]`` foot touching the ground (legs in :data:`LEGS` order).
        tracking_error_deg: ``[batch]`` largest |hinge − prescribed| over all hinges and frames.
        tracking_error_by_hinge_deg: ``[batch, hinge]`` the same for each hinge alone (hinge
            order of the angles given; ``None`` where the result was built without it), to say
            which joint a failed replay could not follow.
        ok: ``[batch]`` finite, not diverged (height within bounds) and tracked (error below
            ``ReplayOptions.max_tracking_error_deg``); a failed scenario is kept (NaN-free zeros are
            not substituted) and listed in ``failed``.
        pitch_deg, roll_deg: the thorax's pitch (positive = nose down) and roll (positive = right
            side down) about its frame's hinges, applied after the yaw (``None`` where a result
            was built without them); with the angles they give the full pose (:mod:`stickjax.mjx.render`).
    """

    t_s: np.ndarray
    x_mm: np.ndarray
    y_mm: np.ndarray
    height_mm: np.ndarray
    heading_deg: np.ndarray
    contact: np.ndarray
    tracking_error_deg: np.ndarray
    ok: np.ndarray
    pitch_deg: np.ndarray | None = None
    roll_deg: np.ndarray | None = None
    feet_mm: np.ndarray | None = None  # [batch, frame, 6, 3] foot sites, world frame
    tracking_error_by_hinge_deg: np.ndarray | None = None  # [batch, hinge]
    hinge_names: tuple[str, ...] | None = None  # the hinges in the order of the angles given

    def scenario(self, i: int) -> ReplayResult:
        """Scenario ``i`` alone, as a batch of one."""
        pick = lambda v: v if v is None or isinstance(v, tuple) or np.ndim(v) == 0 else v[i : i + 1]  # noqa: E731
        return dataclasses.replace(self, **{f.name: pick(getattr(self, f.name)) for f in dataclasses.fields(self)[1:]})

    def worst_hinges(self, i: int = 0, n: int = 3) -> list[tuple[str, float]]:
        """Scenario ``i``'s ``n`` hinges that strayed farthest from their prescribed angles:
        ``(name, degrees)``, largest first (``[]`` where the result has no per-hinge errors)."""
        if self.tracking_error_by_hinge_deg is None:
            return []
        e = np.asarray(self.tracking_error_by_hinge_deg[i])
        names = self.hinge_names or tuple(str(k) for k in range(e.size))
        return [(names[k], float(e[k])) for k in np.argsort(e)[::-1][:n]]

    @property
    def failed(self) -> list[int]:
        return [int(i) for i in np.flatnonzero(~self.ok)]

    def path_length_mm(self) -> np.ndarray:
        return np.sum(np.hypot(np.diff(self.x_mm, axis=1), np.diff(self.y_mm, axis=1)), axis=1)

    def heading_change_deg(self) -> np.ndarray:
        return self.heading_deg[:, -1] - self.heading_deg[:, 0]

    def turn_radius_mm(self) -> np.ndarray:
        """Path length / |heading change in rad| (inf for a straight path)."""
        turn = np.abs(np.deg2rad(self.heading_change_deg()))
        with np.errstate(divide="ignore"):
            return np.where(turn > 1e-6, self.path_length_mm() / np.maximum(turn, 1e-12), np.inf)


def replay(
    angles_deg: np.ndarray,
    grip: np.ndarray,
    geometry: BodyGeometry = BodyGeometry(),
    options: ReplayOptions = ReplayOptions(),
    progress: bool = False,
    *,
    grip_friction: np.ndarray | None = None,
    adhesion_mN: np.ndarray | None = None,
    hold_slip_mm: np.ndarray | None = None,
    hold_time_constant_ms: np.ndarray | None = None,
) -> ReplayResult:
    """Replay joint-angle trajectories on the six-legged body, many scenarios at once.

    Args:
        angles_deg: ``[batch, frame, 6, 3]`` model angles (α, β, γ in deg) per leg in
            :data:`stickjax.mjx.body.LEGS` order, one frame every ``options.frame_dt_s`` seconds
            (use :func:`stickjax.mjx.body.recorded_to_model` for recorded angles).
        grip: ``[batch, frame, 6]`` 1 where a foot grips (has friction), 0 where it slides.
        geometry, options: the body and the engine settings.
        progress: a tqdm bar over the scenarios, advanced after each compiled chunk
            (``options.chunk_size``).
        grip_friction, adhesion_mN: ``[batch]`` each scenario's friction of a gripping foot
            and the pull (mN) on a gripping foot that touches the ground; default the
            geometry's friction and no pull.
        hold_slip_mm, hold_time_constant_ms: ``[batch]`` each scenario's hold of a gripping
            foot at its touchdown point (:class:`ReplayBody`): how far the foot may be pulled
            before it slips (0: no hold) and how soft the hold is; default none.

    Returns:
        A :class:`ReplayResult`; scenarios that diverged have ``ok = False``.

    Raises:
        ValueError: wrong shapes or non-finite input (before anything is compiled).
        ImportError: MuJoCo MJX is not installed (with the install hint).
    """
    a = np.asarray(angles_deg, float)
    g = np.asarray(grip, float)
    if a.ndim != 4 or a.shape[2:] != (6, 3):
        raise ValueError(f"angles_deg must have shape [batch, frame, 6, 3], got {a.shape}")
    if g.shape != a.shape[:3]:
        raise ValueError(f"grip must have shape {a.shape[:3]} (batch, frame, legs), got {g.shape}")
    if a.shape[1] < 2:
        raise ValueError("need at least two frames")
    if not np.all(np.isfinite(a)):
        raise ValueError("angles_deg contains NaN or inf")
    q = np.deg2rad(np.stack([a[..., 0], a[..., 1] - geometry.ctr_horizontal_deg, a[..., 2]], axis=-1))
    q = q.reshape(a.shape[0], a.shape[1], 18)
    body = ReplayBody.of_geometry(geometry, options.timestep_s)
    return replay_hinges(
        q, g, body, options, progress, grip_friction=grip_friction, adhesion_mN=adhesion_mN,
        hold_slip_mm=hold_slip_mm, hold_time_constant_ms=hold_time_constant_ms,
    )  # fmt: skip


def replay_hinges(
    hinges_rad: np.ndarray,
    grip: np.ndarray,
    body: ReplayBody,
    options: ReplayOptions = ReplayOptions(),
    progress: bool = False,
    *,
    grip_friction: np.ndarray | None = None,
    adhesion_mN: np.ndarray | None = None,
    hold_slip_mm: np.ndarray | None = None,
    hold_time_constant_ms: np.ndarray | None = None,
) -> ReplayResult:
    """:func:`replay` on any :class:`ReplayBody`: ``hinges_rad`` ``[batch, frame, hinge]`` in
    ``body.hinges`` order, ``grip`` ``[batch, frame, 6]``; ``grip_friction``, ``adhesion_mN``,
    ``hold_slip_mm`` and ``hold_time_constant_ms`` (``[batch]``, default the body's) set each
    scenario's grip.

    Raises:
        ValueError: wrong shapes, non-finite or negative input (before anything is compiled).
    """
    import jax

    q = np.asarray(hinges_rad, float)
    g = np.asarray(grip, float)
    if q.ndim != 3 or q.shape[2] != len(body.hinges):
        raise ValueError(f"hinges_rad must have shape [batch, frame, {len(body.hinges)}], got {q.shape}")
    if g.shape != q.shape[:2] + (6,):
        raise ValueError(f"grip must have shape {q.shape[:2] + (6,)} (batch, frame, legs), got {g.shape}")
    if q.shape[1] < 2:
        raise ValueError("need at least two frames")
    if not np.all(np.isfinite(q)):
        raise ValueError("hinges_rad contains NaN or inf")
    if np.any((g < 0) | (g > 1)):
        raise ValueError("grip must lie in [0, 1]")
    if not jax.config.jax_enable_x64:
        raise RuntimeError(
            "the replay runs in float64 (MJX's contact solver is unstable in float32 with the near-zero "
            "friction of sliding feet): call jax.config.update('jax_enable_x64', True) first"
        )
    batch = q.shape[0]
    feet = []
    for name, v, default in (
        ("grip_friction", grip_friction, body.grip_friction),
        ("adhesion_mN", adhesion_mN, body.adhesion_mN),
        ("hold_slip_mm", hold_slip_mm, body.hold_slip_mm),
        ("hold_time_constant_ms", hold_time_constant_ms, body.hold_time_constant_ms),
    ):
        v = np.full(batch, default, float) if v is None else np.asarray(v, float)
        if v.shape != (batch,) or not np.all(np.isfinite(v)) or np.any(v < 0):
            raise ValueError(f"{name} must be {batch} finite values >= 0 (one per scenario), got {v}")
        feet.append(v)
    # mN in the model's g·mm/s², ms in s
    friction, adhesion, slip, time_constant = feet[0], feet[1] * 1000.0, feet[2], feet[3] / 1000.0
    if np.any((slip > 0) & (time_constant < 2.0 * options.timestep_s)):
        raise ValueError(
            f"hold_time_constant_ms must be at least two engine steps ({2000.0 * options.timestep_s:g} ms) "
            f"where a foot is held, got {feet[3][slip > 0]}"
        )
    # the grip is an input of the compiled replay, not part of it: bodies that differ only in
    # their default grip share one compile (one with the feet's holds where any scenario holds)
    with_holds = 1.0 if np.any(slip > 0) else 0.0  # only whether the model needs the holds' equalities
    compiled = {"grip_friction": 0.0, "adhesion_mN": 0.0, "hold_slip_mm": with_holds, "hold_time_constant_ms": 0.0}
    run = compiled_replay(dataclasses.replace(body, **compiled), options)
    chunk = options.resolved_chunk(batch, jax.default_backend())
    parts = []
    bar = None
    if progress:
        from tqdm.auto import tqdm

        bar = tqdm(total=batch, desc=f"replay ({chunk} per call)", unit="scenario")
    for start in range(0, batch, chunk):
        idx = np.minimum(np.arange(start, start + chunk), batch - 1)  # pad with the last scenario
        out = run(q[idx], g[idx], friction[idx], adhesion[idx], slip[idx], time_constant[idx])
        parts.append([v[: min(chunk, batch - start)] for v in out])
        if bar is not None:
            bar.update(min(chunk, batch - start))
    if bar is not None:
        bar.close()
    x, y, z, yaw, pitch, roll, contact, err, ok, feet, err_by_hinge = (np.concatenate(v) for v in zip(*parts))
    yaw = np.unwrap(yaw, axis=1)
    return ReplayResult(
        t_s=np.arange(q.shape[1]) * options.frame_dt_s,
        x_mm=x,
        y_mm=y,
        height_mm=z,
        heading_deg=np.rad2deg(yaw - yaw[:, :1]),
        contact=contact,
        tracking_error_deg=np.rad2deg(err),
        ok=ok,
        pitch_deg=np.rad2deg(pitch),
        roll_deg=np.rad2deg(roll),
        feet_mm=feet if options.record_feet else None,
        tracking_error_by_hinge_deg=np.rad2deg(err_by_hinge),
        hinge_names=tuple(body.hinges),
    )


__all__ = [
    "CPU_CHUNK",
    "CPU_WINDOW",
    "HINGE_NAMES",
    "INSTALL_HINT",
    "hinge_qpos_addresses",
    "ReplayBody",
    "compiled_replay",
    "ReplayOptions",
    "ReplayResult",
    "replay",
    "replay_hinges",
    "import_mujoco",
]
