"""``Trajectory``: the result of :func:`stickjax.solve.simulate`, with named accessors in physical units."""

from __future__ import annotations

from typing import Any

import diffrax as dfx
import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array

from stickjax.model.fe import C5, C6, EXTENSOR, FLEXOR


class Trajectory(eqx.Module):
    """Saved states of one run (or a batch of runs under ``vmap``).

    Attributes:
        ts_ms: saved times (ms), shape ``(n_t,)``.
        ys: the model's state pytree with a leading time axis.
        num_steps, num_rejected_steps: solver step counts.
        result_code: diffrax result code (0 = success).
        solver: the solver that made it, as named in summaries (e.g. ``"tsit5"``; with
            ``simulate(solver="auto")``, ``"kvaerno5"`` where the explicit run gave up).
        backend: the integrator that ran it: ``"diffrax"``, ``"lean"`` or ``"numba"`` (what
            ``backend="auto"`` chose).
    """

    ts_ms: Array
    ys: eqx.Module
    num_steps: Array
    num_rejected_steps: Array
    result_code: Array
    solver: str = eqx.field(static=True, default="")
    backend: str = eqx.field(static=True, default="")

    @property
    def finite(self) -> Array:
        """True where every saved state is finite."""
        return jnp.all(jnp.stack([jnp.all(jnp.isfinite(x)) for x in jax.tree.leaves(self.ys)]))

    @property
    def ok(self) -> Array:
        """True where the solver succeeded and every saved state is finite."""
        return (self.result_code == dfx.RESULTS.successful._value) & self.finite

    @property
    def fe(self) -> Any:
        """The FE system's states: ``ys`` itself, or the leg's ``ys.fe`` block."""
        return self.ys.fe if hasattr(self.ys, "fe") else self.ys

    # FTi joint (γ): degrees and deg/s, the units of the paper's figures (the FE system's, or
    # the leg's FE block).
    @property
    def fti_deg(self) -> Array:
        """FTi angle γ (deg), 0 = outstretched, grows with flexion."""
        return jnp.rad2deg(self.fe.gamma_rad)

    @property
    def fti_velocity_deg_s(self) -> Array:
        """dγ/dt (deg/s)."""
        return jnp.rad2deg(self.fe.omega_rad_s)

    @property
    def c5_v_mv(self) -> Array:
        """CPG neuron C5 (extension half) voltage (mV)."""
        return self.fe.cpg_v_mv[..., C5]

    @property
    def c6_v_mv(self) -> Array:
        """CPG neuron C6 (flexion half) voltage (mV)."""
        return self.fe.cpg_v_mv[..., C6]

    @property
    def flexor_mn_v_mv(self) -> Array:
        """MN5 (flexor motoneuron) voltage (mV)."""
        return self.fe.mn_v_mv[..., FLEXOR]

    @property
    def extensor_mn_v_mv(self) -> Array:
        """MN6 (extensor motoneuron) voltage (mV)."""
        return self.fe.mn_v_mv[..., EXTENSOR]

    @property
    def flexor_activation(self) -> Array:
        """Flexor muscle activation in [0, 1]."""
        return self.fe.muscle_activation[..., FLEXOR]

    @property
    def extensor_activation(self) -> Array:
        """Extensor muscle activation in [0, 1]."""
        return self.fe.muscle_activation[..., EXTENSOR]

    def to_numpy(self) -> dict[str, np.ndarray]:
        """Named arrays for saving (``np.savez``)."""
        return {
            "t_ms": np.asarray(self.ts_ms),
            "fti_deg": np.asarray(self.fti_deg),
            "fti_velocity_deg_s": np.asarray(self.fti_velocity_deg_s),
            "c5_v_mv": np.asarray(self.c5_v_mv),
            "c6_v_mv": np.asarray(self.c6_v_mv),
            "flexor_mn_v_mv": np.asarray(self.flexor_mn_v_mv),
            "extensor_mn_v_mv": np.asarray(self.extensor_mn_v_mv),
            "flexor_activation": np.asarray(self.flexor_activation),
            "extensor_activation": np.asarray(self.extensor_activation),
            "spring_switch": np.asarray(self.fe.spring_switch),
            "interneuron_v_mv": np.asarray(self.fe.in_v_mv),
        }
