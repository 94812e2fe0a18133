"""Recorded-data loading: every malformed case on small hand-made files, and the real trials
(skipped with a reason when the data root is absent)."""

import numpy as np
import pytest

from stickjax.analysis import steps as steps_mod
from stickjax.io import recordings as d

REAL = d.data_root() / d.DATASET / "csv"
needs_data = pytest.mark.skipif(
    not REAL.is_dir(), reason=f"recorded data not found at {REAL} (set STICKJAX_DATA to the data root)"
)


def write_trial(path, fti, *, leg="LM", extra=None, gait=None):
    """A minimal trial CSV: the FTi column of ``leg`` plus optional extra columns."""
    cols = {f"{leg}_FTi": fti, **(extra or {})}
    names = list(cols)
    lines = [",".join(names)]
    for i in range(len(fti)):
        lines.append(",".join("" if np.isnan(cols[k][i]) else repr(float(cols[k][i])) for k in names))
    path.write_text("\n".join(lines) + "\n")
    if gait is not None:
        gp = path.with_name(path.stem + "_gait.csv")
        gp.write_text("\n".join([leg] + [str(int(g)) for g in gait]) + "\n")
    return path


def stepping(n=1200, period_samples=160):
    """An FTi trace (inner angle, deg) with a 0.8 s step cycle at 200 Hz."""
    phase = 2 * np.pi * np.arange(n) / period_samples
    return 120.0 - 30.0 * np.sin(phase)


def test_loads_and_converts(tmp_path):
    fti = stepping()
    tr = d.load_trial(write_trial(tmp_path / "t.csv", fti), "LM")
    assert tr.t_ms[1] - tr.t_ms[0] == pytest.approx(5.0)
    np.testing.assert_allclose(tr.gamma_deg, 180.0 - fti)
    assert tr.stance is None and tr.label == "t:LM"


def test_gait_file_is_read(tmp_path):
    fti = stepping()
    gait = (np.sin(2 * np.pi * np.arange(fti.size) / 160) > -0.3).astype(int)
    tr = d.load_trial(write_trial(tmp_path / "t.csv", fti, gait=gait), "LM")
    np.testing.assert_array_equal(tr.stance, gait.astype(bool))
    steps = steps_mod.trial_steps(tr)
    assert np.all(np.isfinite(steps.stance_fraction))


@pytest.mark.parametrize(
    "case, message",
    [
        ("missing_file", "file not found"),
        ("empty", "empty file"),
        ("header_only", "no data rows"),
        ("missing_column", "missing column 'LM_FTi'"),
        ("not_a_number", "row 5: not a number"),
        ("nan_run", "run of 10 NaN samples"),
        ("nan_at_start", "run of 1 NaN samples at rows 2"),
        ("out_of_range", "outside the joint range"),
        ("wrong_sampling", "not sampled at 200 Hz"),
        ("too_short", "need at least 200"),
        ("gait_length", "has 1199 rows"),
        ("gait_values", "stance flag must be 0 or 1"),
    ],
)
def test_malformed_input_names_file_and_column(tmp_path, case, message):
    p = tmp_path / "bad.csv"
    fti = stepping()
    if case == "missing_file":
        pass
    elif case == "empty":
        p.write_text("")
    elif case == "header_only":
        p.write_text("LM_FTi,RM_FTi\n")
    elif case == "missing_column":
        write_trial(p, fti, leg="RM")
    elif case == "not_a_number":
        write_trial(p, fti)
        lines = p.read_text().splitlines()
        lines[4] = "abc"
        p.write_text("\n".join(lines) + "\n")
    elif case == "nan_run":
        fti[100:110] = np.nan
        write_trial(p, fti)
    elif case == "nan_at_start":
        fti[0] = np.nan
        write_trial(p, fti)
    elif case == "out_of_range":
        fti[50] = 190.0
        write_trial(p, fti)
    elif case == "wrong_sampling":
        write_trial(p, fti, extra={"time_s": np.arange(fti.size) / 100.0})
    elif case == "too_short":
        write_trial(p, fti[:50])
    elif case == "gait_length":
        write_trial(p, fti, gait=np.ones(fti.size - 1))
    elif case == "gait_values":
        g = np.ones(fti.size)
        g[7] = 2
        write_trial(p, fti, gait=g)
    with pytest.raises(d.DataError) as err:
        d.load_trial(p, "LM")
    text = str(err.value)
    assert message in text
    assert "bad" in text  # names the file


def test_stance_steps_on_fixture(tmp_path):
    fti = stepping()
    gait = (np.sin(2 * np.pi * np.arange(fti.size) / 160) > -0.3).astype(int)
    tr = d.load_trial(write_trial(tmp_path / "t.csv", fti, gait=gait), "LM")
    steps = steps_mod.stance_steps(tr.t_ms, tr.gamma_deg, tr.stance)
    np.testing.assert_allclose(steps.period_ms, 800.0)
    assert len(steps) == 6  # 7 touchdowns in 1200 frames
    with pytest.raises(d.DataError, match="shape"):
        steps_mod.stance_steps(tr.t_ms, tr.gamma_deg, tr.stance[:-1])


def test_short_nan_gap_is_interpolated(tmp_path):
    fti = stepping()
    fti[300:302] = np.nan
    tr = d.load_trial(write_trial(tmp_path / "t.csv", fti), "LM")
    assert np.all(np.isfinite(tr.gamma_deg))


def test_unknown_leg(tmp_path):
    with pytest.raises(d.DataError, match="unknown leg"):
        d.load_trial(write_trial(tmp_path / "t.csv", stepping()), "XX")


def test_data_root_order(monkeypatch, tmp_path):
    monkeypatch.delenv(d.ENV_VAR, raising=False)
    assert d.data_root() == d.DEFAULT_ROOT
    assert d.DEFAULT_ROOT.parts[-2:] == ("shared", "data")
    monkeypatch.setenv(d.ENV_VAR, str(tmp_path))
    assert d.data_root() == tmp_path
    assert d.data_root("elsewhere") == d.Path("elsewhere")
    assert d.trial_path("Animal_x", tmp_path) == tmp_path / d.DATASET / "csv" / "Animal_x.csv"


def test_turning_points_ignore_small_wiggles():
    t = np.arange(0, 4000, 5.0)
    x = 60 + 30 * np.sin(2 * np.pi * t / 800) + 3 * np.sin(2 * np.pi * t / 37)
    idx, kinds = steps_mod.turning_points(x, 15.0)
    assert np.all(kinds[1:] != kinds[:-1])  # alternate
    assert np.sum(kinds == -1) in (5, 6) and np.sum(kinds == 1) in (5, 6)
    steps = steps_mod.segment_steps(t, x)
    np.testing.assert_allclose(steps.period_ms, 800.0, atol=40.0)
    s = steps_mod.summarize_steps(steps)
    assert s.fti_min_deg == pytest.approx(30.0, abs=4) and s.fti_max_deg == pytest.approx(90.0, abs=4)
    assert s.flexing_fraction == pytest.approx(0.5, abs=0.06)


def test_segment_steps_flexion_fraction_is_exact_for_sawtooth():
    t = np.arange(0, 5000, 1.0)
    ph = (t % 500) / 500
    x = np.where(ph < 0.3, 20 + 60 * ph / 0.3, 80 - 60 * (ph - 0.3) / 0.7)  # 30 % rise
    # Sharp corners: no velocity smoothing (a 40 ms Savitzky-Golay window rounds them).
    s = steps_mod.summarize_steps(steps_mod.segment_steps(t, x, velocity_window_ms=0.0))
    assert s.n_steps == 8  # 10 cycles; the minima at both ends of the trace are not turning points
    assert s.period_ms == pytest.approx(500.0)
    assert s.flexing_fraction == pytest.approx(0.3, abs=0.003)


@needs_data
@pytest.mark.parametrize("trial", ["Animal12_110415_00_22", "Animal12_110415_00_32"])
def test_real_flat_trials(trial):
    for leg in ("LM", "RM"):
        tr = d.load_trial(trial, leg)
        assert tr.stance is not None and len(tr.source) == 2
        s = steps_mod.summarize_steps(steps_mod.trial_steps(tr))
        assert s.n_steps >= 5  # README: 7-8 middle-leg steps per flat trial
        assert 600 < s.period_ms < 1600
        assert 0.3 < s.flexing_fraction < 0.6
        assert 0 < s.fti_min_deg < s.fti_max_deg < 150
        assert 0.5 < s.stance_fraction < 0.85


@needs_data
def test_stance_steps_agree_with_fti_steps_on_real_trial():
    """Touchdown-to-touchdown steps have the same median period as FTi cycles (00_32, RM)."""
    tr = d.load_trial("Animal12_110415_00_32", "RM")
    by_stance = steps_mod.summarize_steps(steps_mod.stance_steps(tr.t_ms, tr.gamma_deg, tr.stance))
    by_fti = steps_mod.summarize_steps(steps_mod.trial_steps(tr))
    assert by_stance.n_steps >= 5
    assert by_stance.period_ms == pytest.approx(by_fti.period_ms, rel=0.1)
    assert np.all(steps_mod.stance_steps(tr.t_ms, tr.gamma_deg, tr.stance).touchdown_phase < 0.05)


@needs_data
def test_real_stair_trial_has_no_gait_file():
    tr = d.load_trial("Animal12_110415_24_27", "LM")
    assert tr.stance is None


def test_flexing_fraction_ignores_noise_and_holds():
    """Holds (slow creep) count for neither phase, and 0.3° noise does not flip them."""
    t = np.arange(0, 6000, 5.0)
    ph = (t % 1000) / 1000
    # rise 0-0.2, hold 0.2-0.5 with a slow creep (+2 deg/s), fall 0.5-0.8, hold 0.8-1
    x = np.select(
        [ph < 0.2, ph < 0.5, ph < 0.8],
        [30 + 60 * ph / 0.2, 90 + 2 * (ph - 0.2), 90.6 - 60.6 * (ph - 0.5) / 0.3],
        30.0,
    )
    tr = d.synthetic_trial(t, x, noise_deg=0.3, seed=1)
    s = steps_mod.summarize_steps(steps_mod.trial_steps(tr))
    assert s.flexing_fraction == pytest.approx(0.2 / 0.5, abs=0.03)


@needs_data
def test_docs_table_of_recorded_trials_matches_the_code():
    """docs/fitting.md lists per-trial summaries; they are what summarize_steps gives."""
    import re

    text = (d.Path(__file__).resolve().parents[1] / "docs" / "fitting.md").read_text()
    rows = re.findall(
        r"^\| (\d\d_\d\d):(\w\w) \| (\d+) \| (\d+) \(IQR \d+\) \| ([\d.]+) \| ([\d.]+)–([\d.]+) \| ([\d.]+) \|$",
        text,
        re.M,
    )
    assert len(rows) == 4
    for trial, leg, n, period, flex, lo, hi, stance in rows:
        s = steps_mod.summarize_steps(steps_mod.trial_steps(d.load_trial(f"Animal12_110415_{trial}", leg)))
        assert s.n_steps == int(n) and round(s.period_ms) == int(period)
        assert f"{s.flexing_fraction:.2f}" == flex and f"{s.stance_fraction:.2f}" == stance
        assert f"{s.fti_min_deg:.1f}" == lo and f"{s.fti_max_deg:.1f}" == hi


def test_default_data_root_is_beside_the_repository():
    """../shared/data relative to the repository, wherever the module sits in the package
    (the move into stickjax/io once pointed it inside the repository, and every test that
    needs the data skipped)."""
    from pathlib import Path

    from conftest import ROOT

    assert d.DEFAULT_ROOT == Path(ROOT).resolve().parent / "shared" / "data"
