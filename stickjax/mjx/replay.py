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
Many scenarios run at once under ``vmap`` (a ``jit``-ed ``lax.scan`` over frames).

MuJoCo is optional: ``pip install 'stickjax[mjx]'``. ``import stickjax`` never imports it.
"""

from __future__ import annotations

import dataclasses
import functools

import numpy as np

from stickjax.mjx.body import JOINTS, LEGS, BodyGeometry, mjcf

CPU_CHUNK = 32

INSTALL_HINT = "the MuJoCo replay needs MuJoCo MJX: pip install 'stickjax[mjx]' (mujoco, mujoco-mjx)"


#: What mujoco-mjx prints when it probes its optional Warp backend, which stickjax does not use.
_WARP_PROBE = ("Failed to import warp:", "Failed to import mujoco_warp:")


def import_mujoco():
    """``(mujoco, mujoco.mjx)``, or ImportError with the install hint. mujoco-mjx prints two
    lines to stdout at import when the optional ``warp`` package is missing; those two are
    dropped, anything else it prints is passed on."""
    import contextlib
    import io

    printed = io.StringIO()
    try:
        with contextlib.redirect_stdout(printed):
            import mujoco
            from mujoco import mjx
    except ImportError as err:  # pragma: no cover - exercised by a test with a fake import
        raise ImportError(INSTALL_HINT) from err
    finally:
        for line in printed.getvalue().splitlines():
            if not line.startswith(_WARP_PROBE):
                print(line)
    return mujoco, mjx


@dataclasses.dataclass(frozen=True)
class ReplayOptions:
    """Engine settings: MuJoCo step (s) and substeps per input frame."""

    timestep_s: float = 0.001
    substeps: int = 5
    max_height_factor: float = 4.0  # a body higher than this × its start height has diverged
    max_tracking_error_deg: float = 15.0  # a hinge that strays farther was not replayed: failed
    chunk_size: int | None = None  # scenarios per compiled call; None: 32 on the CPU, all elsewhere
    record_feet: bool = False  # return every foot's position per frame (ReplayResult.feet_mm; 144 B/frame/scenario)

    def __post_init__(self):
        if not self.timestep_s > 0:
            raise ValueError(f"timestep_s must be > 0, got {self.timestep_s}")
        if int(self.substeps) < 1:
            raise ValueError(f"substeps must be >= 1, got {self.substeps}")
        if not self.max_tracking_error_deg > 0:
            raise ValueError(f"max_tracking_error_deg must be > 0, got {self.max_tracking_error_deg}")
        if self.chunk_size is not None and int(self.chunk_size) < 1:
            raise ValueError(f"chunk_size must be >= 1 or None, got {self.chunk_size}")

    def resolved_chunk(self, batch: int, backend: str) -> int:
        """Scenarios per compiled call. On the CPU the default is :data:`CPU_CHUNK`: with
        jaxlib 0.10 a batch of 64 or more deadlocked XLA's CPU thread pool (all threads idle,
        the result never ready), while 32 ran; on an accelerator the whole batch runs at once."""
        if self.chunk_size is not None:
            return min(int(self.chunk_size), batch)
        return min(CPU_CHUNK, batch) if backend == "cpu" else batch

    @property
    def frame_dt_s(self) -> float:
        return self.timestep_s * self.substeps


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

    def scenario(self, i: int) -> ReplayResult:
        """Scenario ``i`` alone, as a batch of one."""
        pick = lambda v: None if v is None or np.ndim(v) == 0 else v[i : i + 1]  # noqa: E731
        return dataclasses.replace(self, **{f.name: pick(getattr(self, f.name)) for f in dataclasses.fields(self)[1:]})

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


HINGE_NAMES = tuple(f"{leg}_{j}" for leg in LEGS for j in JOINTS)  # joints and their equalities


@dataclasses.dataclass(frozen=True)
class ReplayBody:
    """What the replay needs of a body: its MJCF (a ``thorax`` body on ``body_x/y/z`` slides
    and ``body_yaw/pitch/roll`` hinges, a ``thorax_centre`` site, a ``<leg>_foot`` geom and site
    per leg, and one joint equality per hinge named as the hinge), the hinges in input order,
    the grip and slide friction of the feet and the foot radius (mm)."""

    xml: str
    hinges: tuple[str, ...]
    grip_friction: float
    slide_friction: float
    foot_radius_mm: float
    actuated: bool = False  # hinges driven by position actuators named as the hinges, not equalities
    adhesion_mN: float = 0.0  # pull of a gripping foot onto the ground while it touches it (mN)

    @classmethod
    def of_geometry(cls, geometry: BodyGeometry, timestep_s: float) -> ReplayBody:
        """The reconstructed three-hinge body of :mod:`stickjax.mjx.body`."""
        return cls(
            mjcf(geometry, timestep_s),
            HINGE_NAMES,
            geometry.grip_friction,
            geometry.slide_friction,
            geometry.foot_radius_mm,
        )


def hinge_qpos_addresses(model, hinges: tuple[str, ...] = HINGE_NAMES) -> np.ndarray:
    """``qpos`` indices of the leg hinges of a replay model (default: the 18 of an
    :func:`stickjax.mjx.body.mjcf` model, in :data:`stickjax.mjx.body.LEGS` ×
    :data:`stickjax.mjx.body.JOINTS` order)."""
    return np.asarray([model.jnt_qposadr[model.joint(n).id] for n in hinges])


@functools.lru_cache(maxsize=8)
def compiled_replay(spec: ReplayBody, options: ReplayOptions):
    """The jitted batched replay of ``spec`` with ``options`` (cached: one compile per body and
    engine settings; :func:`replay_hinges` passes the grip as an input)."""
    import jax
    import jax.numpy as jnp

    mujoco, mjx = import_mujoco()
    model = mujoco.MjModel.from_xml_string(spec.xml)
    model.opt.timestep = options.timestep_s
    qadr = hinge_qpos_addresses(model, spec.hinges)
    if spec.actuated:
        act_ids = np.asarray([model.actuator(n).id for n in spec.hinges])
    else:
        eq_ids = np.asarray([model.equality(n).id for n in spec.hinges])
    foot_geoms = np.asarray([model.geom(f"{leg}_foot").id for leg in LEGS])
    foot_sites = np.asarray([model.site(f"{leg}_foot").id for leg in LEGS])
    foot_bodies = np.asarray(model.geom_bodyid[foot_geoms])
    body = np.asarray([model.jnt_qposadr[model.joint(f"body_{n}").id] for n in ("x", "y", "z", "yaw", "pitch", "roll")])
    centre = model.site("thorax_centre").id
    mx = mjx.put_model(model)
    h0 = float(model.body("thorax").pos[2])
    radius = spec.foot_radius_mm
    n_sub = int(options.substeps)

    def pull(d, g, adhesion):
        """``xfrc_applied`` with each gripping foot that touches the ground pulled down by
        ``adhesion`` (g·mm/s²), applied at the foot (the torque about the body's centre of mass)."""
        touching = d.site_xpos[foot_sites, 2] < radius + 0.05
        force = jnp.zeros((6, 3)).at[:, 2].set(-adhesion * g * touching)
        torque = jnp.cross(d.site_xpos[foot_sites] - d.xipos[foot_bodies], force)
        return d.xfrc_applied.at[foot_bodies].set(jnp.concatenate([force, torque], axis=1))

    def one(angles_rad, grip, grip_friction, adhesion):
        d0 = mjx.make_data(mx)
        d0 = d0.replace(qpos=d0.qpos.at[qadr].set(angles_rad[0]))
        friction0 = mx.geom_friction

        def frame(d, inputs):
            a0, a1, g = inputs
            slide = spec.slide_friction
            fr = friction0.at[foot_geoms, 0].set(slide + g * (grip_friction - slide))
            fr = fr.at[foot_geoms, 1].set(g * 0.005).at[foot_geoms, 2].set(g * 1e-4)
            m = mx.replace(geom_friction=fr)

            def sub(d, k):
                target = a0 + (a1 - a0) * (k + 1.0) / n_sub
                d = d.replace(xfrc_applied=pull(d, g, adhesion))
                if spec.actuated:
                    return mjx.step(m, d.replace(ctrl=d.ctrl.at[act_ids].set(target))), None
                m_k = m.replace(eq_data=m.eq_data.at[eq_ids, 0].set(target))
                return mjx.step(m_k, d), None

            d, _ = jax.lax.scan(sub, d, jnp.arange(n_sub, dtype=angles_rad.dtype))
            q = d.qpos
            yaw = q[body[3]]
            foot_z = d.site_xpos[foot_sites, 2]
            err = jnp.max(jnp.abs(q[qadr] - a1))
            c = d.site_xpos[centre]
            feet = d.site_xpos[foot_sites] if options.record_feet else jnp.zeros((0, 3))
            return d, (c[0], c[1], c[2], yaw, q[body[4]], q[body[5]], foot_z < radius + 0.05, err, feet)

        inputs = (angles_rad[:-1], angles_rad[1:], grip[1:])
        _, (x, y, z, yaw, pitch, roll, contact, err, feet) = jax.lax.scan(frame, d0, inputs)
        first = lambda v0, v: jnp.concatenate([jnp.reshape(v0, (1,) + v.shape[1:]), v])  # noqa: E731
        c0 = jnp.asarray(model.body("thorax").pos + model.site_pos[centre])  # the centre at the start
        x, y, z, yaw = first(c0[0], x), first(c0[1], y), first(c0[2], z), first(0.0, yaw)
        pitch, roll = first(0.0, pitch), first(0.0, roll)
        contact = first(jnp.zeros(6, bool), contact)
        feet = jnp.concatenate([feet[:1], feet])  # frame 0: the first step's (the start is not stepped)
        finite = jnp.all(jnp.isfinite(x) & jnp.isfinite(y) & jnp.isfinite(z) & jnp.isfinite(yaw))
        err = jnp.max(err)
        ok = finite & jnp.all(z < options.max_height_factor * h0) & jnp.all(z > 0.0)
        ok = ok & (err < np.deg2rad(options.max_tracking_error_deg))
        return x, y, z, yaw, pitch, roll, contact, err, ok, feet

    return jax.jit(jax.vmap(one))


def replay(
    angles_deg: np.ndarray,
    grip: np.ndarray,
    geometry: BodyGeometry = BodyGeometry(),
    options: ReplayOptions = ReplayOptions(),
    progress: bool = False,
    *,
    grip_friction: np.ndarray | None = None,
    adhesion_mN: np.ndarray | None = None,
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
    return replay_hinges(q, g, body, options, progress, grip_friction=grip_friction, adhesion_mN=adhesion_mN)


def replay_hinges(
    hinges_rad: np.ndarray,
    grip: np.ndarray,
    body: ReplayBody,
    options: ReplayOptions = ReplayOptions(),
    progress: bool = False,
    *,
    grip_friction: np.ndarray | None = None,
    adhesion_mN: np.ndarray | None = None,
) -> ReplayResult:
    """:func:`replay` on any :class:`ReplayBody`: ``hinges_rad`` ``[batch, frame, hinge]`` in
    ``body.hinges`` order, ``grip`` ``[batch, frame, 6]``; ``grip_friction`` and ``adhesion_mN``
    (``[batch]``, default the body's) set each scenario's grip.

    Raises:
        ValueError: wrong shapes, non-finite or negative input (before anything is compiled).
    """
    import jax
    import jax.numpy as jnp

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
    ):
        v = np.full(batch, default, float) if v is None else np.asarray(v, float)
        if v.shape != (batch,) or not np.all(np.isfinite(v)) or np.any(v < 0):
            raise ValueError(f"{name} must be {batch} finite values >= 0 (one per scenario), got {v}")
        feet.append(v)
    friction, adhesion = feet[0], feet[1] * 1000.0  # mN in the model's g·mm/s²
    # the grip is an input of the compiled replay, not part of it: bodies that differ only in
    # their default grip share one compile
    run = compiled_replay(dataclasses.replace(body, grip_friction=0.0, adhesion_mN=0.0), options)
    chunk = options.resolved_chunk(batch, jax.default_backend())
    parts = []
    bar = None
    if progress:
        from tqdm.auto import tqdm

        bar = tqdm(total=batch, desc=f"replay ({chunk} per call)", unit="scenario")
    for start in range(0, batch, chunk):
        idx = np.minimum(np.arange(start, start + chunk), batch - 1)  # pad with the last scenario
        out = run(jnp.asarray(q[idx]), jnp.asarray(g[idx]), jnp.asarray(friction[idx]), jnp.asarray(adhesion[idx]))
        parts.append([np.asarray(v)[: min(chunk, batch - start)] for v in out])
        if bar is not None:
            bar.update(min(chunk, batch - start))
    if bar is not None:
        bar.close()
    x, y, z, yaw, pitch, roll, contact, err, ok, feet = (np.concatenate(v) for v in zip(*parts))  # NumPy from here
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
    )


__all__ = [
    "INSTALL_HINT",
    "ReplayBody",
    "compiled_replay",
    "ReplayOptions",
    "ReplayResult",
    "replay",
    "replay_hinges",
    "import_mujoco",
]
