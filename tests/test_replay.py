"""The six-legged MJX replay: body conventions, batching, failures, optional import, T8."""

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from conftest import ROOT

from stickjax.mjx.body import LEGS, BodyGeometry, mjcf, model_to_recorded, recorded_to_model

GEOM = BodyGeometry()


def test_one_leg_foot_position_by_hand():
    # α = 90° (straight out), β = 40° (femur horizontal), γ = 90° (tibia straight down)
    foot = GEOM.foot_offset_mm(90.0, 40.0, 90.0, left=True)
    np.testing.assert_allclose(foot, [0.0, 1.5 + 12.0, -12.0], atol=1e-12)
    # α = 180° (pointing back), femur raised 30°, tibia continuing it (γ = 0)
    foot = GEOM.foot_offset_mm(180.0, 70.0, 0.0, left=False)
    reach = 1.5 + 24.0 * np.cos(np.deg2rad(30.0))
    np.testing.assert_allclose(foot, [-reach, 0.0, 24.0 * np.sin(np.deg2rad(30.0))], atol=1e-12)


def test_mujoco_body_matches_the_hand_kinematics():
    mujoco = pytest.importorskip("mujoco")
    m = mujoco.MjModel.from_xml_string(mjcf(GEOM))
    d = mujoco.MjData(m)
    rng = np.random.default_rng(0)
    angles = {leg: (rng.uniform(20, 150), rng.uniform(20, 80), rng.uniform(30, 120)) for leg in LEGS}
    for leg, (a, b, c) in angles.items():
        for joint, value in zip(("thc", "ctr", "fti"), (a, b - GEOM.ctr_horizontal_deg, c)):
            d.qpos[m.jnt_qposadr[m.joint(f"{leg}_{joint}").id]] = np.deg2rad(value)
    mujoco.mj_kinematics(m, d)
    for leg, (a, b, c) in angles.items():
        i = GEOM.pose_index(leg)
        coxa = np.asarray(
            [GEOM.coxa_x_mm[i], GEOM.coxa_y_mm[i] * (1 if leg[0] == "L" else -1), m.body("thorax").pos[2]]
        )
        expected = coxa + GEOM.foot_offset_mm(a, b, c, left=leg[0] == "L")
        np.testing.assert_allclose(d.site_xpos[m.site(f"{leg}_foot").id], expected, atol=1e-9)


def test_feet_in_the_touch_posture_start_on_the_ground():
    # The body starts at the height where a foot at (β, γ) = (30°, 50°) touches: its sphere, not
    # its centre, meets the ground. Starting the spheres 0.35 mm inside the ground kicked the
    # body up on the first steps and made some scenarios blow up (one of the replay benchmark's
    # 256, on the CPU and the GPU alike); starting them 0.05 mm above it made the landing
    # sensitive to round-off.
    mujoco = pytest.importorskip("mujoco")
    m = mujoco.MjModel.from_xml_string(mjcf(GEOM))
    d = mujoco.MjData(m)
    for leg in LEGS:
        for joint, value in zip(("thc", "ctr", "fti"), (90.0, 30.0 - GEOM.ctr_horizontal_deg, 50.0)):
            d.qpos[m.jnt_qposadr[m.joint(f"{leg}_{joint}").id]] = np.deg2rad(value)
    mujoco.mj_kinematics(m, d)
    gaps = [d.site_xpos[m.site(f"{leg}_foot").id][2] - GEOM.foot_radius_mm for leg in LEGS]
    np.testing.assert_allclose(gaps, 0.0, atol=1e-4)  # MJCF positions are written rounded


def test_friction_cone_is_a_checked_body_setting(tmp_path):
    """Elliptic cones by default (pyramidal ones threw hinges with the sliding feet's 1e-4
    friction); pyramidal on request, in Python and in a replay job's [body] table; anything
    else is refused."""
    from stickjax.io.errors import ConfigError
    from stickjax.io.job_files import load_replay_job

    assert 'cone="elliptic"' in mjcf(GEOM)
    assert 'cone="pyramidal"' in mjcf(BodyGeometry(friction_cone="pyramidal"))
    with pytest.raises(ValueError, match="friction_cone"):
        BodyGeometry(friction_cone="round")
    text = Path(ROOT, "configs", "curve_walking.toml").read_text()
    text = text.replace('params = "params/leg.toml"', f'params = "{Path(ROOT, "configs", "params", "leg.toml")}"')
    job = tmp_path / "cw.toml"
    job.write_text(text + '\n[body]\nfriction_cone = "pyramidal"\n')
    assert load_replay_job(job).geometry.friction_cone == "pyramidal"
    job.write_text(text + '\n[body]\nfriction_cone = "round"\n')
    with pytest.raises(ConfigError, match="friction_cone"):
        load_replay_job(job)


def test_recorded_angle_convention_round_trip():
    thc, ctr, fti = np.asarray([-33.0, 17.0]), np.asarray([-22.0, 19.0]), np.asarray([36.0, 172.0])
    alpha, beta, gamma = recorded_to_model(thc, ctr, fti, GEOM)
    np.testing.assert_allclose(alpha, [123.0, 73.0])  # retraction (ThC < 0) is α > 90°
    np.testing.assert_allclose(gamma, [144.0, 8.0])  # γ = 180° − FTi, as for the fits
    back = model_to_recorded(alpha, beta, gamma, GEOM)
    for x, y in zip(back, (thc, ctr, fti)):
        np.testing.assert_allclose(x, y, atol=1e-12)


def test_recorded_columns_round_trip(data_root):
    from stickjax.mjx.recorded_walking import load_six_legs

    rec = load_six_legs("Animal12_110415_00_32", data_root)
    alpha, beta, gamma = (rec.angles_deg[..., k] for k in range(3))
    thc, ctr, fti = model_to_recorded(alpha, beta, gamma, GEOM)
    np.testing.assert_allclose(thc, rec.raw["ThC"], atol=1e-9)
    np.testing.assert_allclose(fti, rec.raw["FTi"], atol=1e-9)
    # in stance the legs retract: α rises
    lm = LEGS.index("LM")
    rising = np.gradient(alpha[:, lm])[rec.stance[:, lm] > 0]
    assert np.mean(rising > 0) > 0.7


def test_import_stickjax_does_not_import_mujoco():
    code = "import sys, stickjax, stickjax.mjx.body; assert 'mujoco' not in sys.modules, 'mujoco imported'"
    subprocess.run([sys.executable, "-c", code], check=True, cwd=ROOT)


@pytest.mark.mjx
def test_importing_mujoco_prints_nothing_about_its_optional_warp_backend():
    """mujoco-mjx prints "Failed to import warp" twice where the optional ``warp`` is missing;
    stickjax's import keeps those two lines off the user's screen and passes on anything else."""
    pytest.importorskip("mujoco")
    code = "from stickjax.mjx.replay import import_mujoco; import_mujoco(); print('imported')"
    out = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "imported", out.stdout


def test_missing_mujoco_gives_an_install_hint(monkeypatch):
    import stickjax.mjx.replay as rp

    monkeypatch.setitem(sys.modules, "mujoco", None)
    with pytest.raises(ImportError, match=r"pip install 'stickjax\[mjx\]'"):
        rp.import_mujoco()


# (frames, scenarios) of the short replays in the default suite (tests/test_render.py too). The
# frames may differ (the replay compiles a window of frames); another number of scenarios, body
# or engine setting compiles the body's step again (about 20 s on 2 cores).
SHARED_SHAPE = (40, 2)


def _still(n_frames=60, batch=1):
    angles = np.zeros((batch, n_frames, 6, 3))
    for i, leg in enumerate(LEGS):
        angles[:, :, i] = GEOM.passive_pose_deg[GEOM.pose_index(leg)]
    return angles, np.zeros((batch, n_frames, 6))


def test_replay_rejects_bad_input():
    from stickjax.mjx.replay import replay

    angles, grip = _still()
    with pytest.raises(ValueError, match="shape"):
        replay(angles[0], grip[0])
    with pytest.raises(ValueError, match="grip"):
        replay(angles, grip[:, :, :5])
    bad = angles.copy()
    bad[0, 3, 1, 0] = np.nan
    with pytest.raises(ValueError, match="NaN"):
        replay(bad, grip)


@pytest.mark.mjx
@pytest.mark.slow  # about 30 s on 2 cores; the masked-scenario test below also runs a batch
def test_batched_replay_equals_single_and_repeats_exactly(capsys):
    pytest.importorskip("mujoco.mjx")
    from stickjax.mjx.replay import replay

    angles, grip = _still(80, batch=3)
    t = np.arange(80) * 0.005
    for b, amp in enumerate((10.0, 20.0, 30.0)):  # three different middle-leg swings
        angles[b, :, LEGS.index("LM"), 0] = 90.0 + amp * np.sin(2 * np.pi * t / 0.4)
        grip[b, :, LEGS.index("LM")] = 1.0
    batch = replay(angles, grip)
    again = replay(angles, grip)
    single = replay(angles[1:2], grip[1:2])
    assert batch.ok.all()
    np.testing.assert_array_equal(batch.x_mm, again.x_mm)
    # A batch is vectorised differently from a single run, so round-off differs, and the stiff
    # foot contacts amplify it: measured 3e-9 mm and 3e-8° after 0.4 s with the elliptic
    # friction cones (7e-4 mm with the pyramidal ones used before). Equal within 1e-5 mm and
    # 1e-5°, not bit for bit.
    np.testing.assert_allclose(single.x_mm[0], batch.x_mm[1], rtol=0, atol=1e-5)
    np.testing.assert_allclose(single.heading_deg[0], batch.heading_deg[1], rtol=0, atol=1e-5)
    assert batch.tracking_error_deg.max() < 2.0
    # Chunked (two compiled calls, the last padded) equals one call over the whole batch.
    from stickjax.mjx.replay import ReplayOptions

    capsys.readouterr()
    chunked = replay(angles, grip, options=ReplayOptions(chunk_size=2), progress=True)
    assert "3/3" in capsys.readouterr().err  # the bar counts scenarios, not padded chunks
    np.testing.assert_array_equal(chunked.ok, batch.ok)
    np.testing.assert_allclose(chunked.x_mm, batch.x_mm, rtol=0, atol=1e-2)
    np.testing.assert_allclose(chunked.tracking_error_deg, batch.tracking_error_deg, rtol=0, atol=1e-2)


@pytest.mark.mjx
def test_the_first_frame_is_the_start_pose():
    """Frame 0 is the body as built (thorax centre midway between front and hind coxae, at the
    start height), and the body standing still does not jump from it."""
    pytest.importorskip("mujoco.mjx")
    from stickjax.mjx.replay import replay

    angles, grip = _still(*SHARED_SHAPE)  # the masked-scenario test's shape: one compiled replay for both
    r = replay(angles, grip)
    x_mid = 0.5 * (GEOM.coxa_x_mm[0] + GEOM.coxa_x_mm[2])
    np.testing.assert_allclose([r.x_mm[0, 0], r.y_mm[0, 0]], [x_mid, 0.0], atol=1e-9)
    np.testing.assert_allclose(r.height_mm[0, 0], GEOM.body_height_mm() + GEOM.foot_radius_mm, atol=1e-3)
    assert np.max(np.abs(np.diff(r.x_mm[0]))) < 0.05 and np.max(np.abs(np.diff(r.y_mm[0]))) < 0.05
    # On the CPU a longer replay (two windows and part of a third) compiles nothing new, and
    # its first frames are the short one's, bit for bit: the window does not change the result.
    from jax._src import monitoring

    from stickjax.mjx.replay import CPU_WINDOW

    events: list[str] = []
    listen = lambda event, duration, **_: events.append(event) if "compil" in event else None  # noqa: E731
    monitoring.register_event_duration_secs_listener(listen)
    try:
        longer = replay(*_still(2 * CPU_WINDOW + 9, batch=SHARED_SHAPE[1]))
    finally:
        monitoring.unregister_event_duration_listener(listen)
    assert events == [], events
    assert longer.x_mm.shape == (SHARED_SHAPE[1], 2 * CPU_WINDOW + 9) and longer.ok.all()
    np.testing.assert_array_equal(longer.x_mm[:, : SHARED_SHAPE[0]], r.x_mm)
    np.testing.assert_array_equal(longer.heading_deg[:, : SHARED_SHAPE[0]], r.heading_deg)


@pytest.mark.mjx
def test_adhesion_pulls_only_gripping_feet_that_touch_the_ground():
    """A gripping foot on the ground pulled down by 20 mN presses the standing body lower than
    no pull; a sliding foot is not pulled (the grip flag switches it); a bad value is refused."""
    pytest.importorskip("mujoco.mjx")
    from stickjax.mjx.replay import replay

    angles, grip = _still(*SHARED_SHAPE)  # one compiled replay with the tests beside it
    pulled = replay(angles, grip + 1.0, adhesion_mN=np.array([0.0, 20.0]))
    assert pulled.ok.all()
    sink = pulled.height_mm[0, -1] - pulled.height_mm[1, -1]
    assert sink > 1e-3, sink  # the contacts give under the extra load
    sliding = replay(angles, grip, adhesion_mN=np.array([0.0, 20.0]))
    np.testing.assert_array_equal(sliding.height_mm[0], sliding.height_mm[1])
    default = replay(angles, grip + 1.0)
    np.testing.assert_array_equal(default.height_mm[0], pulled.height_mm[0])  # off unless asked
    one = pulled.scenario(1)
    assert one.x_mm.shape == (1, SHARED_SHAPE[0]) and one.t_s.shape == (SHARED_SHAPE[0],)
    np.testing.assert_array_equal(one.height_mm[0], pulled.height_mm[1])
    # the grip is an input: another default friction reuses the compiled replay
    from stickjax.mjx.replay import compiled_replay

    before = compiled_replay.cache_info().misses
    replay(angles, grip, BodyGeometry(grip_friction=GEOM.grip_friction + 0.5))
    assert compiled_replay.cache_info().misses == before
    with pytest.raises(ValueError, match="adhesion_mN"):
        replay(angles, grip, adhesion_mN=np.array([0.0, -1.0]))
    with pytest.raises(ValueError, match="grip_friction"):
        replay(angles, grip, grip_friction=np.array([1.0]))


@pytest.mark.mjx
def test_the_hold_keeps_a_gripping_foot_within_its_slip_distance():
    """Both middle legs swing back 20° while their feet grip (the other feet slide). Without a
    hold each middle foot slides 0.9 mm; held at its touchdown point it travels no farther than
    the hold's slip distance (plus the hold's give); without a grip the hold does nothing; the
    hold's equalities are in the model only where it is used; bad values are refused."""
    pytest.importorskip("mujoco.mjx")
    from stickjax.mjx.replay import ReplayOptions, replay

    angles, grip = _still(*SHARED_SHAPE)
    middle = [LEGS.index("LM"), LEGS.index("RM")]
    for i in middle:
        angles[:, :, i, 0] += 20.0 * np.linspace(0.0, 1.0, SHARED_SHAPE[0])[None, :]  # α towards the back
    stance = grip.copy()
    stance[:, :, middle] = 1.0
    options = ReplayOptions(record_feet=True)

    def travel_mm(slip_mm, flags=stance):
        r = replay(
            angles, flags, GEOM, options, hold_slip_mm=np.asarray(slip_mm), hold_time_constant_ms=np.full(2, 5.0)
        )
        assert r.ok.all()
        feet = r.feet_mm[:, :, middle, :2]
        return np.max(np.hypot(*np.moveaxis(feet[:, -1] - feet[:, 1], -1, 0)), axis=1), r

    (free, half), r = travel_mm([0.0, 0.5])
    # each hinge's own stray: the largest is the replay's, and a held middle leg's swing strays
    # most in one of the middle legs' hinges (hinge order: LEGS, their hinges in turn)
    by_hinge = r.tracking_error_by_hinge_deg
    assert by_hinge.shape == (2, angles.shape[2] * angles.shape[3])
    np.testing.assert_array_equal(by_hinge.max(axis=1), r.tracking_error_deg)
    per_leg = angles.shape[3]
    assert int(np.argmax(by_hinge[1])) // per_leg in middle, by_hinge[1].reshape(-1, per_leg).round(2)
    worst = r.worst_hinges(1, n=2)
    assert worst[0] == (r.hinge_names[int(np.argmax(by_hinge[1]))], by_hinge[1].max())
    assert worst[0][0][:2] in ("LM", "RM") and worst[0][1] >= worst[1][1]
    assert r.scenario(1).hinge_names == r.hinge_names and r.scenario(1).worst_hinges() == r.worst_hinges(1)
    # slip 0 in a batch with holds: no hold (a model without the hold's equalities, compiled
    # for the tests beside this one, moves the body the same)
    plain = replay(angles, stance, GEOM)
    np.testing.assert_allclose(r.x_mm[0], plain.x_mm[0], atol=1e-3)
    (tenth, half_again), _ = travel_mm([0.1, 0.5])
    assert free > 0.8, free
    assert 0.4 < half < 0.6 < free, (free, half)
    # a slip distance below the hold's give (its stretch under the push) lets the foot slip on
    assert half < tenth < free, (free, half, tenth)
    np.testing.assert_allclose(half_again, half, rtol=1e-9)  # scenarios of a batch are independent
    _, swinging = travel_mm([0.0, 0.5], grip)
    np.testing.assert_array_equal(swinging.x_mm[0], swinging.x_mm[1])
    import mujoco

    from stickjax.mjx.replay_engine import _with_holds

    plain = mujoco.MjModel.from_xml_string(_xml(GEOM))
    held = mujoco.MjModel.from_xml_string(_with_holds(_xml(GEOM), plain))
    assert held.neq == plain.neq + 6 and not any(held.eq_active0[plain.neq :])
    with pytest.raises(ValueError, match="hold_slip_mm"):
        replay(angles, grip, hold_slip_mm=np.array([0.0, -1.0]))
    with pytest.raises(ValueError, match="two engine steps"):
        replay(angles, grip, hold_slip_mm=np.array([0.5, 0.5]), hold_time_constant_ms=np.array([5.0, 1.0]))


def _xml(geometry):
    from stickjax.mjx.replay import ReplayBody

    return ReplayBody.of_geometry(geometry, 0.001).xml


def test_replay_chunk_defaults():
    from stickjax.mjx.replay import CPU_CHUNK, CPU_WINDOW, ReplayOptions

    assert ReplayOptions().resolved_chunk(1000, "cpu") == CPU_CHUNK
    assert ReplayOptions().resolved_chunk(1000, "gpu") == 1000
    assert ReplayOptions(chunk_size=7).resolved_chunk(5, "gpu") == 5
    with pytest.raises(ValueError, match="chunk_size"):
        ReplayOptions(chunk_size=0)
    # frames per compiled call: a window on the CPU, all frames on an accelerator
    assert ReplayOptions().resolved_window(400, "cpu") == CPU_WINDOW < 400
    assert ReplayOptions().resolved_window(400, "gpu") == 400
    assert ReplayOptions(window_frames=16).resolved_window(400, "gpu") == 16
    with pytest.raises(ValueError, match="window_frames"):
        ReplayOptions(window_frames=0)


@pytest.mark.mjx
def test_a_diverging_scenario_is_masked_and_reported():
    pytest.importorskip("mujoco.mjx")
    from stickjax.mjx.replay import replay

    angles, grip = _still(*SHARED_SHAPE)
    # scenario 1 slams every femur down through the ground from one frame to the next
    angles[1, 20:, :, 1] = -80.0
    r = replay(angles, grip)
    assert r.ok[0] and not r.ok[1]
    assert r.failed == [1]


@pytest.mark.mjx
@pytest.mark.slow  # about a minute; masking in the default suite: test_a_diverging_scenario_is_masked_and_reported
def test_a_scenario_whose_hinges_were_not_followed_is_failed():
    pytest.importorskip("mujoco.mjx")
    from stickjax.mjx.replay import ReplayOptions, replay

    angles, grip = _still(40, batch=1)
    angles[0, :, LEGS.index("LM"), 0] += np.linspace(0.0, 20.0, 40)
    r = replay(angles, grip)
    assert r.ok[0] and r.tracking_error_deg[0] < 2.0
    strict = replay(angles, grip, options=ReplayOptions(max_tracking_error_deg=r.tracking_error_deg[0] / 2))
    assert not strict.ok[0] and strict.failed == [0]


@pytest.fixture(scope="module")
def short_curve_walking():
    """One forward step, three turning steps, one forward step (fast-suite version of T8)."""
    pytest.importorskip("mujoco.mjx")
    import stickjax as sj
    from stickjax.mjx.curve_walking import CurveWalking, run_curve_walking
    from stickjax.solve import numba_loop
    from stickjax.solve.simulate import trace_count

    def compiled() -> int:  # jax traces of the solve, and fields generated for the numba loop
        return trace_count() + numba_loop.field_for.cache_info().misses

    model, _ = sj.load_params(f"{ROOT}/configs/params/leg.toml", "leg")
    numba_loop.field_for.cache_clear()  # a structure generated by an earlier test counts again
    before = compiled()
    out = run_curve_walking(model, CurveWalking(forward_steps=1, turn_steps=3, after_steps=1))
    _TRACES["curve walking"] = compiled() - before
    return out


_TRACES: dict[str, int] = {}


@pytest.mark.mjx
def test_the_three_leg_runs_of_curve_walking_share_one_compiled_solve(short_curve_walking):
    """The forward probe and then the right leg and both turns of the left leg: two compiled
    solves, not four (their commands have one structure and one set of switch times), whether
    they run on the lean loop (traced) or, as ``backend="auto"`` now runs them, on numba."""
    assert 1 <= _TRACES["curve walking"] <= 2


@pytest.mark.mjx
def test_reconstructed_body_backward_inner_leg_turns_more_sharply_than_sideward(short_curve_walking):
    """What of T8 the reconstructed body meets: both turns go to the inner (left) side, the
    backward turn changes heading more and on a tighter radius, and forward walking before the
    turn is the same in both."""
    result, legs, m = short_curve_walking
    a, b = m["backward"], m["sideward"]
    assert a["ok"] and b["ok"]
    assert a["heading_change_deg"] > 30.0 and b["heading_change_deg"] > 30.0  # left turns
    assert a["heading_change_deg"] > 1.3 * b["heading_change_deg"]
    assert a["turn_radius_mm"] < b["turn_radius_mm"]
    before = result.t_s * 1000.0 < legs["commands_ms"]["backward"][0]
    # the two left-leg simulations step alike before the command (one set of switch times):
    # the same body path to round-off, which the contacts may amplify a little
    np.testing.assert_allclose(result.x_mm[0, before], result.x_mm[1, before], atol=0.05)
    assert max(a["tracking_error_deg"], b["tracking_error_deg"]) < 6.0


@pytest.mark.mjx
@pytest.mark.slow  # about 45 s on 2 cores; the decomposition study of docs/replay.md
def test_single_leg_contributions_separate_the_two_middle_legs():
    """The decomposition behind docs/replay.md: with the outer leg frozen, the backward inner
    leg still turns the body left, the sideward one less (it pulls the body sideways; the
    sign of its small turn depends on the scenario: +60° here, −75° in the full job); the
    outer leg alone turns it left in both; the unfrozen rows are turns A and B."""
    pytest.importorskip("mujoco.mjx")
    import stickjax as sj
    from stickjax.mjx.curve_walking import CurveWalking, single_leg_contributions

    model, _ = sj.load_params(f"{ROOT}/configs/params/leg.toml", "leg")
    c = single_leg_contributions(model, CurveWalking(forward_steps=1, turn_steps=3, after_steps=1))
    assert all(v["ok"] for turn in c.values() for v in turn.values())
    back, side = c["backward"], c["sideward"]
    assert back["inner_only"]["heading_change_deg"] > 30.0
    assert abs(side["inner_only"]["heading_change_deg"]) < back["inner_only"]["heading_change_deg"]
    assert back["outer_only"]["heading_change_deg"] > 30.0 and side["outer_only"]["heading_change_deg"] > 30.0
    assert back["both"]["heading_change_deg"] > side["both"]["heading_change_deg"]


def test_stride_path_leaves_out_the_sway_within_each_step():
    """A body that walks at 10 mm/s along x and sways ±3 mm sideways with the step: the stride
    path (once per period, at the command's phase) is the 10 mm/s × 2 s walked; the arc
    length also counts the sway. The middle feet's contact shares are those of the pattern."""
    from stickjax.mjx.curve_walking import turn_metrics
    from stickjax.mjx.replay import ReplayResult

    period_ms, dt = 500.0, 0.005
    t = np.arange(0.0, 3.0 + dt / 2, dt)
    x = 10.0 * t
    y = 3.0 * np.sin(2 * np.pi * t * 1000.0 / period_ms)
    heading = 20.0 * t  # deg
    two = lambda v: np.stack([v, v])  # noqa: E731
    contact = np.zeros((2, t.size, 6), bool)
    phase = (t * 1000.0 / period_ms) % 1.0
    contact[:, :, 1] = phase < 0.25  # LM touches for the first quarter of each step
    contact[:, :, 4] = (phase >= 0.2) & (phase < 0.7)  # RM for half of it, overlapping LM by 0.05
    result = ReplayResult(t, two(x), two(y), two(np.ones_like(t)), two(heading), contact, np.zeros(2), np.ones(2, bool))
    legs = {"period_ms": period_ms, "commands_ms": {"backward": (500.0, 2000.0), "sideward": (500.0, 2000.0)}}
    m = turn_metrics(result, legs)["backward"]
    np.testing.assert_allclose(m["stride_path_mm"], 10.0 * 2.0, rtol=1e-9)  # 0.5 s .. 2.5 s
    assert m["path_length_mm"] > 1.5 * m["stride_path_mm"]
    np.testing.assert_allclose(m["heading_change_deg"], 40.0, atol=0.2)
    np.testing.assert_allclose(m["stride_turn_radius_mm"], 20.0 / np.deg2rad(m["heading_change_deg"]))
    np.testing.assert_allclose(
        [m["contact_fraction_LM"], m["contact_fraction_RM"], m["contact_fraction_both_middle"]],
        [0.25, 0.5, 0.05],
        atol=0.01,  # whole steps plus one frame
    )


def _check_t8_evaluation(m):
    """The T8 flags are the restated criteria applied to the reported numbers, and the metrics
    are plain JSON (a NumPy bool once broke summary.json)."""
    import json

    assert json.loads(json.dumps(m)) == m
    a, s, t8 = m["backward"], m["sideward"], m["T8"]
    heading = abs(a["heading_change_deg"]) / abs(s["heading_change_deg"])
    distance = s["stride_path_phase_mean_mm"] / a["stride_path_phase_mean_mm"]
    assert t8["heading_ratio_backward_over_sideward"] == pytest.approx(heading)
    assert t8["distance_ratio_sideward_over_backward"] == pytest.approx(distance)
    assert t8["backward_turns_more_sharply"] == (heading >= 1.5)
    assert t8["sideward_walks_farther"] == (distance >= 1.5)
    radius_smaller = a["stride_turn_radius_phase_mean_mm"] < s["stride_turn_radius_phase_mean_mm"]
    assert t8["backward_radius_smaller"] == radius_smaller
    assert t8["met"] == (heading >= 1.5 and distance >= 1.5 and radius_smaller)
    for turn in (a, s):  # the arc length is reported beside the stride path
        assert turn["path_length_mm"] > 0 and np.isfinite(turn["turn_radius_mm"])


@pytest.mark.mjx
def test_reconstructed_body_backward_turn_is_at_least_1_5_times_sharper(short_curve_walking):
    """T8 (restated), first claim: heading change backward ≥ 1.5 × sideward."""
    _, _, m = short_curve_walking
    _check_t8_evaluation(m)
    assert m["T8"]["heading_ratio_backward_over_sideward"] >= 1.5


@pytest.mark.mjx
def test_reconstructed_body_backward_turn_radius_is_smaller(short_curve_walking):
    """T8 (restated), third claim: a smaller turn radius backward, on the phase-averaged stride
    path (and on the arc, reported beside it)."""
    _, _, m = short_curve_walking
    assert m["T8"]["backward_radius_smaller"]
    assert m["backward"]["turn_radius_mm"] < m["sideward"]["turn_radius_mm"]


@pytest.mark.mjx
@pytest.mark.xfail(
    strict=True,
    reason="T8's second claim is not met on the reconstructed body: averaged over sampling phases the "
    "sideward turn walks 0.63x (short scenario) / 0.81x (full job) the backward one, not >= 1.5x; the "
    "command-phase stride path had shown the opposite (docs/replay.md). To be re-measured on the body "
    "of the replay-body issue (T11).",
)
def test_reconstructed_body_sideward_turn_walks_at_least_1_5_times_farther(short_curve_walking):
    """T8 (restated), second claim: walking distance sideward ≥ 1.5 × backward, on the stride
    path averaged over all sampling phases of the step."""
    _, _, m = short_curve_walking
    assert m["T8"]["distance_ratio_sideward_over_backward"] >= 1.5


def test_phase_averaged_stride_path_treats_every_sampling_phase_alike():
    """A body that moves only in the first half of each step: sampled at the command phase the
    stride path is exact whatever the phase; averaged over phases it is too, and it does not
    depend on when the command came."""
    from stickjax.mjx.curve_walking import turn_metrics
    from stickjax.mjx.replay import ReplayResult

    period_ms, dt = 500.0, 0.005
    t = np.arange(0.0, 4.0 + dt / 2, dt)
    phase = (t * 1000.0 / period_ms) % 1.0
    steps_done = np.floor(t * 1000.0 / period_ms)
    x = 5.0 * (steps_done + np.minimum(phase, 0.5) * 2.0)  # 5 mm per step, all in the first half
    two = lambda v: np.stack([v, v])  # noqa: E731
    result = ReplayResult(
        t, two(x), two(np.zeros_like(t)), two(np.ones_like(t)), two(10.0 * t), np.zeros((2, t.size, 6), bool),
        np.zeros(2), np.ones(2, bool),
    )  # fmt: skip
    for on in (500.0, 600.0, 720.0):
        legs = {"period_ms": period_ms, "commands_ms": {"backward": (on, on + 1500.0), "sideward": (on, on + 1500.0)}}
        m = turn_metrics(result, legs)["backward"]
        np.testing.assert_allclose(m["stride_path_phase_mean_mm"], 5.0 * 4, rtol=1e-9)  # four whole steps
        np.testing.assert_allclose(m["stride_path_mm"], 20.0, rtol=1e-9)


@pytest.fixture(scope="module")
def curve_walking_job(tmp_path_factory):
    """The full scenario (configs/curve_walking.toml) run through the CLI: its output folder."""
    pytest.importorskip("mujoco.mjx")
    from stickjax.app.cli import main

    out = tmp_path_factory.mktemp("cw") / "out"
    assert main(["replay", f"{ROOT}/configs/curve_walking.toml", "--out", str(out)]) == 0
    return out


def _summary(out):
    import json

    return json.loads((out / "summary.json").read_text())


@pytest.mark.slow
@pytest.mark.mjx
def test_curve_walking_job_through_the_cli(curve_walking_job):
    """The full scenario writes its summary and figures."""
    out = curve_walking_job
    s = _summary(out)
    for turn in ("backward", "sideward"):
        for key in ("heading_change_deg", "path_length_mm", "turn_radius_mm", "stride_path_mm"):
            assert np.isfinite(s["metrics"][turn][key])
    assert abs(s["metrics"]["backward"]["heading_change_deg"]) > abs(s["metrics"]["sideward"]["heading_change_deg"])
    assert (out / "paths.png").stat().st_size > 10_000 and (out / "frames.png").stat().st_size > 10_000


@pytest.mark.slow
@pytest.mark.mjx
def test_reconstructed_body_full_scenario_t8_restated(curve_walking_job):
    """T8 (restated) on the full job: the flags follow the numbers; the heading and radius
    claims hold; the phase-averaged walking distance is written beside the arc length."""
    m = _summary(curve_walking_job)["metrics"]
    _check_t8_evaluation(m)
    assert m["T8"]["backward_turns_more_sharply"] and m["T8"]["backward_radius_smaller"]


@pytest.mark.slow
@pytest.mark.mjx
@pytest.mark.xfail(strict=True, reason="phase-averaged walking distance ratio 0.81 (< 1.5) on the reconstructed body")
def test_reconstructed_body_full_scenario_sideward_walks_at_least_1_5_times_farther(curve_walking_job):
    m = _summary(curve_walking_job)["metrics"]
    assert m["T8"]["sideward_walks_farther"]


@pytest.fixture(scope="module")
def reconstructed_recorded_replay(tmp_path_factory):
    """The recorded trial of configs/replay_reconstructed.toml (6.2 s, six legs, the
    reconstructed body) through the CLI: its summary's metrics."""
    import json

    pytest.importorskip("mujoco.mjx")
    from stickjax.app.cli import main
    from stickjax.io import recordings

    root = recordings.data_root()
    if not (root / recordings.DATASET / "csv").is_dir():
        pytest.skip(f"recorded data not found at {root / recordings.DATASET} (set STICKJAX_DATA to the data root)")
    out = tmp_path_factory.mktemp("rec") / "rec"
    cfg = f"{ROOT}/configs/replay_reconstructed.toml"
    assert main(["replay", cfg, "--out", str(out), "--data", str(root), "--no-figure"]) == 0
    return json.loads((out / "summary.json").read_text())["metrics"]


@pytest.mark.mjx
def test_recorded_replay_runs_and_compares(reconstructed_recorded_replay):
    """The replay runs, tracks the recorded angles and compares with the recording's own
    heading and speed (the recording's values, not the replay's, are asserted here; T11 below)."""
    m = reconstructed_recorded_replay
    assert m["ok"]
    assert m["recorded_heading_change_deg"] == pytest.approx(-3.748, abs=0.01)  # the recording
    assert m["recorded_mean_speed_mm_s"] == pytest.approx(47.21, abs=0.01)
    assert m["tracking_error_deg"] < 15.0  # the replay's own bound (ReplayOptions)
    for key in ("speed_ratio", "sim_heading_change_deg", "heading_change_error_deg", "heading_error_mean_abs_deg"):
        assert np.isfinite(m[key])
    assert m["heading_change_error_deg"] == pytest.approx(
        m["sim_heading_change_deg"] - m["recorded_heading_change_deg"], abs=1e-9
    )


@pytest.mark.mjx
@pytest.mark.xfail(
    strict=True,
    reason="T11 replay half on the reconstructed body: heading change error 61.1 deg (> 10), speed ratio 0.677 "
    "(outside 0.85-1.15), measured 2026-12-22; the animal's body is configs/replay_recorded.toml",
)
def test_t11_replay_half_on_the_reconstructed_body(reconstructed_recorded_replay):
    m = reconstructed_recorded_replay
    assert m["ok"]
    assert abs(m["heading_change_error_deg"]) <= 10.0
    assert abs(m["speed_ratio"] - 1.0) <= 0.15


def test_replay_animation_writes_one_gif_frame_per_interval(tmp_path):
    pytest.importorskip("matplotlib")
    from PIL import Image

    from stickjax.app.plotting import frame_strip_figure, replay_animation
    from stickjax.mjx.replay import ReplayResult

    geometry = BodyGeometry()
    n = 50  # 0.25 s at 200 Hz, the body walking along +x while turning left
    t = np.arange(n) * 0.005
    angles, _ = _still(n, batch=2)
    fake = ReplayResult(
        t_s=t,
        x_mm=np.tile(20.0 * t, (2, 1)),
        y_mm=np.zeros((2, n)),
        height_mm=np.full((2, n), 12.0),
        heading_deg=np.stack([40.0 * t, 80.0 * t]),
        contact=np.zeros((2, n, 6), bool),
        tracking_error_deg=np.zeros(2),
        ok=np.ones(2, bool),
    )
    count = replay_animation(fake, angles, geometry, ["a", "b"], tmp_path / "turns.gif", frame_dt_s=0.025)
    assert count == 10
    with Image.open(tmp_path / "turns.gif") as gif:
        assert gif.n_frames == 10
    frame_strip_figure(fake, angles, geometry, ["a", "b"], tmp_path / "frames.png", n_frames=3)
    assert (tmp_path / "frames.png").stat().st_size > 0
    with pytest.raises(ValueError, match="frame_dt_s"):
        replay_animation(fake, angles, geometry, ["a", "b"], tmp_path / "x.gif", frame_dt_s=0.0)


def test_a_replay_that_is_not_ok_names_the_hinge_that_strayed_farthest():
    from stickjax.app.replay_job import not_ok_message
    from stickjax.mjx.replay import ReplayResult

    n = 4
    two = lambda v: np.stack([v, v])  # noqa: E731
    result = ReplayResult(
        t_s=np.arange(n) * 0.005, x_mm=two(np.zeros(n)), y_mm=two(np.zeros(n)), height_mm=two(np.ones(n)),
        heading_deg=two(np.zeros(n)), contact=np.zeros((2, n, 6), bool), tracking_error_deg=np.array([1.0, 51.8]),
        ok=np.array([True, False]), tracking_error_by_hinge_deg=np.array([[1.0, 0.5, 0.2], [3.0, 51.8, 7.0]]),
        hinge_names=("LM_pro", "LM_sup", "LM_ctr"),
    )  # fmt: skip
    assert result.worst_hinges(1, 2) == [("LM_sup", 51.8), ("LM_ctr", 7.0)]
    message = not_ok_message(result)
    assert message is not None and "scenario 1 (worst hinge LM_sup, 51.8°)" in message and "0 (" not in message
    ok = ReplayResult(**{**result.__dict__, "ok": np.array([True, True])})
    assert not_ok_message(ok) is None
    plain = ReplayResult(**{**result.__dict__, "tracking_error_by_hinge_deg": None})  # built without per-hinge errors
    assert plain.worst_hinges(1) == [] and "scenario 1;" in not_ok_message(plain)
