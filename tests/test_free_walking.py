"""Variant e of issue 33: ``coupling.fe_pathway_in_swing`` moves the LD → FE pathway (β → IN12)
from the stance gate (0, published) to the swing gate (1)."""

from __future__ import annotations

import equinox as eqx
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import ROOT

import stickjax as sj
from stickjax.io.params import params_to_toml
from stickjax.model.fe import IN12
from stickjax.model.leg import DEFAULTS, LegCommands

LEG = f"{ROOT}/configs/params/leg.toml"


@pytest.fixture(scope="module")
def leg():
    return sj.load_params(LEG, "leg")[0]


def _in12_rate(model, beta_deg: float, w: float, beta_to_fe_ns: float | None = None) -> float:
    """dV/dt of IN12 (mV/ms) at the leg's start state with the CTr joint set to ``beta_deg``."""
    c = model.coupling
    theta = jnp.deg2rad((beta_deg - c.beta_offset_deg) / c.beta_gain)
    m = eqx.tree_at(lambda x: x.coupling.fe_pathway_in_swing, model, jnp.asarray(w))
    if beta_to_fe_ns is not None:
        m = eqx.tree_at(lambda x: x.coupling.beta_to_fe_ns, m, jnp.asarray(beta_to_fe_ns))
    y = m.initial_state()
    y = eqx.tree_at(lambda s: s.ld.gamma_rad, y, theta)
    assert float(m.beta_deg(y)) == pytest.approx(beta_deg)
    return float(m(0.0, y, LegCommands.forward()).fe.in_v_mv[IN12])


def test_the_pathway_signals_stance_by_default_and_swing_with_the_switch(leg):
    thr = float(leg.coupling.beta_threshold_fe_deg)
    stance, swing = thr - 20.0, thr + 20.0  # small β = leg down
    silent = {b: _in12_rate(leg, b, 0.0, beta_to_fe_ns=0.0) for b in (stance, swing)}
    drive = {(b, w): _in12_rate(leg, b, w) - silent[b] for b in (stance, swing) for w in (0.0, 1.0)}
    on = drive[(stance, 0.0)]  # published (0): β excites IN12 in stance
    assert on > 1e-3
    assert abs(drive[(swing, 0.0)]) < 1e-3 * on  # and not in swing (the gate's smooth tail only)
    # the switch (1): the same excitation, in swing instead
    assert drive[(swing, 1.0)] == pytest.approx(on, rel=0.05)
    assert abs(drive[(stance, 1.0)]) < 1e-3 * on


def test_a_parameter_file_without_the_switch_loads_the_published_pathway(tmp_path):
    text = "\n".join(line for line in open(LEG).read().splitlines() if not line.startswith("fe_pathway_in_swing"))
    old = tmp_path / "old_leg.toml"
    old.write_text(text + "\n")
    model, prov = sj.load_params(old, "leg")
    value, label = DEFAULTS[("SensoryCoupling", "fe_pathway_in_swing")]
    assert float(model.coupling.fe_pathway_in_swing) == value == 0.0
    assert prov["coupling.fe_pathway_in_swing"] == label and label.startswith("published:")
    assert "fe_pathway_in_swing = { value = 0.0" in params_to_toml(model, prov)  # written out from then on
    # a value is a parameter leaf: set by --set like any other, labelled override
    switched, prov = sj.load_params(LEG, "leg", {"coupling.fe_pathway_in_swing": 1.0})
    assert float(switched.coupling.fe_pathway_in_swing) == 1.0
    assert prov["coupling.fe_pathway_in_swing"] == "override: --set"
    assert np.asarray(switched.coupling.beta_to_fe_ns) == np.asarray(model.coupling.beta_to_fe_ns)


def test_the_variant_e_parameter_file_is_what_its_script_writes(tmp_path):
    """configs/params/leg_free_walking.toml (for fit jobs, which take no params.* overrides) is
    leg.toml with the switch at 1, as `studies/free_walking_coordination.py --write-params`
    writes it."""
    import importlib.util

    spec = importlib.util.spec_from_file_location("fwc", f"{ROOT}/studies/free_walking_coordination.py")
    assert spec is not None and spec.loader is not None
    fwc = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(fwc)
    fwc.write_params(tmp_path / "leg_free_walking.toml")
    committed = open(f"{ROOT}/configs/params/leg_free_walking.toml").read()
    assert (tmp_path / "leg_free_walking.toml").read_text() == committed
    model, prov = sj.load_params(f"{ROOT}/configs/params/leg_free_walking.toml", "leg")
    assert float(model.coupling.fe_pathway_in_swing) == 1.0 and prov["coupling.fe_pathway_in_swing"].startswith(
        "reconstructed:"
    )
