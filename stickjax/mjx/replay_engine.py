"""The compiled step of the MJX replay (:mod:`stickjax.mjx.replay`): the engine settings, what
the replay needs of a body, and the batched program that steps it through a window of frames.

MuJoCo is optional: ``pip install 'stickjax[mjx]'``. Importing this module does not import it.
"""

from __future__ import annotations

import dataclasses
import functools

import numpy as np

from stickjax.mjx.body import JOINTS, LEGS, BodyGeometry, mjcf

CPU_CHUNK = 32
CPU_WINDOW = 64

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
    #: input frames per compiled call (the last window holds the last pose): replays of any
    #: length then share one compiled program per body, engine settings and scenarios per call.
    #: None: :data:`CPU_WINDOW` on the CPU, where compiling dominates; all frames elsewhere,
    #: where each further call cost about 1 % of the run (benchmarks/README.md)
    window_frames: int | None = None

    def __post_init__(self):
        if not self.timestep_s > 0:
            raise ValueError(f"timestep_s must be > 0, got {self.timestep_s}")
        if int(self.substeps) < 1:
            raise ValueError(f"substeps must be >= 1, got {self.substeps}")
        if not self.max_tracking_error_deg > 0:
            raise ValueError(f"max_tracking_error_deg must be > 0, got {self.max_tracking_error_deg}")
        if self.chunk_size is not None and int(self.chunk_size) < 1:
            raise ValueError(f"chunk_size must be >= 1 or None, got {self.chunk_size}")
        if self.window_frames is not None and int(self.window_frames) < 1:
            raise ValueError(f"window_frames must be >= 1 or None, got {self.window_frames}")

    def resolved_chunk(self, batch: int, backend: str) -> int:
        """Scenarios per compiled call. On the CPU the default is :data:`CPU_CHUNK`: with
        jaxlib 0.10 a batch of 64 or more deadlocked XLA's CPU thread pool (all threads idle,
        the result never ready), while 32 ran; on an accelerator the whole batch runs at once."""
        if self.chunk_size is not None:
            return min(int(self.chunk_size), batch)
        return min(CPU_CHUNK, batch) if backend == "cpu" else batch

    def resolved_window(self, frame_pairs: int, backend: str) -> int:
        """Frame pairs stepped per compiled call (:attr:`window_frames`)."""
        if self.window_frames is not None:
            return int(self.window_frames)
        return CPU_WINDOW if backend == "cpu" else max(frame_pairs, 1)

    @property
    def frame_dt_s(self) -> float:
        return self.timestep_s * self.substeps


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
    # the pads' hold: a gripping foot that touches down is held at that point by a connect
    # equality to the world (soft with the time constant hold_time_constant_ms, MuJoCo's
    # solref); a foot pulled farther than hold_slip_mm along the ground slips, and the hold
    # point is dragged along; one lifted more than hold_slip_mm lets go. 0 = no hold (the model
    # then has no hold equalities)
    hold_slip_mm: float = 0.0
    hold_time_constant_ms: float = 5.0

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


def _with_holds(xml: str, model) -> str:
    """``xml`` with a connect equality ``<leg>_hold`` per foot, inactive, from the foot site's
    body to the world (the replay sets its world point and switches it)."""
    lines = []
    for leg in LEGS:
        site = model.site(f"{leg}_foot")
        x, y, z = site.pos
        body = model.body(int(site.bodyid[0])).name
        lines.append(
            f'    <connect name="{leg}_hold" body1="{body}" body2="world" anchor="{x} {y} {z}" active="false"/>'
        )
    if "</equality>" not in xml:
        raise ValueError("the body's MJCF has no <equality> section for the feet's holds")
    return xml.replace("</equality>", "\n".join(lines) + "\n  </equality>", 1)


@functools.lru_cache(maxsize=8)
def compiled_replay(spec: ReplayBody, options: ReplayOptions):
    """The batched replay of ``spec`` with ``options``: ``run(angles_rad, grip, grip_friction,
    adhesion, hold_slip, hold_time_constant)`` on ``[scenario, frame, ...]`` inputs (the force in
    the model's g·mm/s², the slip in mm, the time constant in s) gives NumPy ``(x, y, z, yaw,
    pitch, roll, contact, err, ok, feet, err_by_hinge)`` (``err``: the largest stray of any hinge;
    ``err_by_hinge [scenario, hinge]``: each hinge's own, in radians). The hold's equalities are in the model only where
    ``spec.hold_slip_mm > 0``. It steps ``options.window_frames`` frames per compiled call, so
    that on the CPU one compile (per body, engine settings and number of scenarios) serves every
    trial length (cached; :func:`replay_hinges` passes the grip as an input)."""
    import jax
    import jax.numpy as jnp

    mujoco, mjx = import_mujoco()
    model = mujoco.MjModel.from_xml_string(spec.xml)
    if spec.hold_slip_mm > 0:
        model = mujoco.MjModel.from_xml_string(_with_holds(spec.xml, model))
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

    holds = spec.hold_slip_mm > 0
    hold_ids = np.asarray([model.equality(f"{leg}_hold").id for leg in LEGS]) if holds else None

    def pull(d, p, g, adhesion):
        """``xfrc_applied`` with each gripping foot that touches the ground pulled down by
        ``adhesion`` (g·mm/s²), applied at the foot (the torque about the body's centre of mass)."""
        touching = p[:, 2] < radius + 0.05
        force = jnp.zeros((6, 3)).at[:, 2].set(-adhesion * g * touching)
        torque = jnp.cross(p - d.xipos[foot_bodies], force)
        return d.xfrc_applied.at[foot_bodies].set(jnp.concatenate([force, torque], axis=1))

    def hold_points(hold, p, g, slip):
        """The feet's holds after a step: a gripping foot that touches the ground is held where
        it touched down until its grip ends or it is lifted more than ``slip`` above that point
        (the pads let go); one pulled farther than ``slip`` along the ground drags its hold
        point along."""
        anchor, held = hold
        held = held & (p[:, 2] - anchor[:, 2] <= slip)
        now = (slip > 0.0) & (g > 0.5) & (held | (p[:, 2] < radius + 0.05))  # slip 0: no hold
        anchor = jnp.where((now & ~held)[:, None], p, anchor)
        along = (p - anchor).at[:, 2].set(0.0)
        length = jnp.sqrt(jnp.sum(along**2, axis=1) + 1e-24)
        anchor = anchor + along * (jnp.maximum(length - slip, 0.0) / length)[:, None]
        return anchor, now

    def start(angles0_rad):
        d0 = mjx.make_data(mx)
        d0 = d0.replace(qpos=d0.qpos.at[qadr].set(angles0_rad))
        p0 = mjx.forward(mx, d0).site_xpos[foot_sites]
        return d0, (p0, jnp.zeros(6, bool))

    def advance(state, a0s, a1s, grips, grip_friction, adhesion, slip, time_constant):
        """``state`` (the engine's data and the feet's holds) stepped through the frame pairs
        ``(a0s[i], a1s[i])`` (one window)."""
        friction0 = mx.geom_friction

        def frame(state, inputs):
            a0, a1, g = inputs
            slide = spec.slide_friction
            fr = friction0.at[foot_geoms, 0].set(slide + g * (grip_friction - slide))
            fr = fr.at[foot_geoms, 1].set(g * 0.005).at[foot_geoms, 2].set(g * 1e-4)
            m = mx.replace(geom_friction=fr)

            def sub(state, k):
                d, hold = state
                target = a0 + (a1 - a0) * (k + 1.0) / n_sub
                # the feet where the last step began (before the first step: the start pose's)
                p = jnp.where(d.time > 0.0, d.site_xpos[foot_sites], hold[0])
                d = d.replace(xfrc_applied=pull(d, p, g, adhesion))
                m_k = m
                if holds:
                    hold = hold_points(hold, p, g, slip)
                    d = d.replace(eq_active=d.eq_active.at[hold_ids].set(hold[1]))
                    m_k = m.replace(
                        eq_data=m.eq_data.at[hold_ids, 3:6].set(hold[0]),
                        eq_solref=m.eq_solref.at[hold_ids, 0].set(time_constant),
                    )
                if spec.actuated:
                    return (mjx.step(m_k, d.replace(ctrl=d.ctrl.at[act_ids].set(target))), hold), None
                m_k = m_k.replace(eq_data=m_k.eq_data.at[eq_ids, 0].set(target))
                return (mjx.step(m_k, d), hold), None

            state, _ = jax.lax.scan(sub, state, jnp.arange(n_sub, dtype=a0s.dtype))
            d = state[0]
            q = d.qpos
            yaw = q[body[3]]
            foot_z = d.site_xpos[foot_sites, 2]
            err = jnp.abs(q[qadr] - a1)  # each hinge's stray from its target at the frame's end
            c = d.site_xpos[centre]
            feet = d.site_xpos[foot_sites] if options.record_feet else jnp.zeros((0, 3))
            return state, (c[0], c[1], c[2], yaw, q[body[4]], q[body[5]], foot_z < radius + 0.05, err, feet)

        return jax.lax.scan(frame, state, (a0s, a1s, grips))

    # the engine state of one window is given to the next (donated: no copy of it is kept)
    start_batch, advance_batch = jax.jit(jax.vmap(start)), jax.jit(jax.vmap(advance), donate_argnums=0)
    c0 = np.asarray(model.body("thorax").pos + model.site_pos[centre])  # the centre at the start
    max_err_rad = np.deg2rad(options.max_tracking_error_deg)

    def run(angles_rad, grip, grip_friction, adhesion, hold_slip, hold_time_constant):
        a, g = np.asarray(angles_rad), np.asarray(grip)
        n = a.shape[1] - 1  # frame pairs, each stepped from the first pose to the second
        window = options.resolved_window(n, jax.default_backend())
        hold = -n % window  # frames added to fill the last window: the last pose and grip, held
        a = np.concatenate([a, np.repeat(a[:, -1:], hold, axis=1)], axis=1)
        g = np.concatenate([g, np.repeat(g[:, -1:], hold, axis=1)], axis=1)
        a0, a1, gs = a[:, :-1], a[:, 1:], g[:, 1:]
        feet_in = [jnp.asarray(v) for v in (grip_friction, adhesion, hold_slip, hold_time_constant)]
        d = start_batch(jnp.asarray(a[:, 0]))
        parts = []
        for i in range(0, n + hold, window):
            w = slice(i, i + window)
            d, out = advance_batch(d, jnp.asarray(a0[:, w]), jnp.asarray(a1[:, w]), jnp.asarray(gs[:, w]), *feet_in)
            parts.append(out)  # on the device until every window is queued (no wait in between)
        x, y, z, yaw, pitch, roll, contact, err, feet = (
            np.concatenate([np.asarray(part) for part in v], axis=1)[:, :n] for v in zip(*parts)
        )
        first = lambda v0, v: np.concatenate([np.broadcast_to(v0, v[:, :1].shape), v], axis=1)  # noqa: E731
        x, y, z, yaw = first(c0[0], x), first(c0[1], y), first(c0[2], z), first(0.0, yaw)
        pitch, roll, contact = first(0.0, pitch), first(0.0, roll), first(False, contact)
        feet = np.concatenate([feet[:, :1], feet], axis=1)  # frame 0: the first step's (the start is not stepped)
        finite = np.all(np.isfinite(x) & np.isfinite(y) & np.isfinite(z) & np.isfinite(yaw), axis=1)
        err_by_hinge = np.max(err, axis=1)
        err = np.max(err_by_hinge, axis=1)
        ok = finite & np.all(z < options.max_height_factor * h0, axis=1) & np.all(z > 0.0, axis=1)
        ok = ok & (err < max_err_rad)
        return x, y, z, yaw, pitch, roll, contact, err, ok, feet, err_by_hinge

    return run
