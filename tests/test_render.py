"""Offscreen MuJoCo rendering of replayed poses, and the matplotlib fallback of the frame strip."""

import numpy as np
import pytest

from stickjax.mjx.body import LEGS, BodyGeometry

GEOM = BodyGeometry()


@pytest.fixture(scope="module")
def walked():
    """A short replay in which the left middle leg swings while gripping, so the body moves,
    yaws and tilts: ``(result, angles)``."""
    pytest.importorskip("mujoco.mjx")
    from stickjax.mjx.replay import replay

    n, batch = 40, 2  # the shape of tests/test_replay.py's SHARED_SHAPE: one compiled replay
    angles = np.zeros((batch, n, 6, 3))
    for i, leg in enumerate(LEGS):
        angles[:, :, i] = GEOM.passive_pose_deg[GEOM.pose_index(leg)]
    t = np.arange(n) * 0.005
    angles[0, :, LEGS.index("LM"), 0] = 90.0 + 30.0 * np.sin(2 * np.pi * t / 0.4)  # half a swing
    grip = np.zeros((batch, n, 6))
    grip[0, :, LEGS.index("LM")] = 1.0
    result = replay(angles, grip)
    assert result.ok[0]
    return result, angles


@pytest.mark.mjx
def test_the_rendered_pose_puts_the_thorax_where_the_replay_recorded_it(walked):
    import mujoco

    from stickjax.mjx.body import mjcf
    from stickjax.mjx.render import pose_qpos

    result, angles = walked
    assert np.ptp(result.heading_deg[0]) > 1.0 and np.ptp(result.roll_deg[0]) > 0.01  # it moved and tilted
    model = mujoco.MjModel.from_xml_string(mjcf(GEOM))
    data = mujoco.MjData(model)
    centre = model.site("thorax_centre").id
    for f in (0, 20, 39):
        data.qpos[:] = pose_qpos(model, result, angles, GEOM, 0, f)
        mujoco.mj_kinematics(model, data)
        np.testing.assert_allclose(
            data.site_xpos[centre], [result.x_mm[0, f], result.y_mm[0, f], result.height_mm[0, f]], atol=1e-9
        )
        # the body's forward axis points along the recorded heading, tilted by the recorded pitch
        forward = data.xmat[model.body("thorax").id].reshape(3, 3)[:, 0]
        h, p = np.deg2rad(result.heading_deg[0, f]), np.deg2rad(result.pitch_deg[0, f])
        np.testing.assert_allclose(forward, [np.cos(h) * np.cos(p), np.sin(h) * np.cos(p), -np.sin(p)], atol=1e-9)


@pytest.mark.mjx
def test_render_frames_draws_the_body(walked):
    from stickjax.mjx.render import RenderUnavailable, render_frames

    result, angles = walked
    try:
        images, backend = render_frames(result, angles, GEOM, 0, [0, 20], width=160, height=120)
    except RenderUnavailable as err:
        pytest.skip(f"no OpenGL context here: {err}")
    assert len(images) == 2 and images[0].shape == (120, 160, 3) and images[0].dtype == np.uint8
    for im in images:
        assert im.std() > 10.0  # not a blank frame
        red = (im[..., 0] > 150) & (im[..., 1] < 90) & (im[..., 2] < 90)
        assert red.sum() > 5, "the driven middle legs (red) are not in the picture"
    assert not np.array_equal(images[0], images[1])  # the leg moved
    assert backend


@pytest.mark.mjx
def test_frame_strip_falls_back_to_matplotlib_without_opengl(walked, tmp_path, monkeypatch):
    import stickjax.mjx.render as render
    from stickjax.app.plotting import frame_strip_figure

    def broken():
        raise OSError("no display")

    monkeypatch.setattr(render, "_backends", lambda *a: [("fake", broken)])
    result, angles = walked
    used = frame_strip_figure(result, angles, GEOM, ["one"], tmp_path / "f.png", n_frames=2)
    assert used == "matplotlib" and (tmp_path / "f.png").stat().st_size > 5_000
    with pytest.raises(render.RenderUnavailable, match="fake: OSError: no display"):
        frame_strip_figure(result, angles, GEOM, ["one"], tmp_path / "g.png", n_frames=2, renderer="mujoco")
    with pytest.raises(ValueError, match="renderer"):
        frame_strip_figure(result, angles, GEOM, ["one"], tmp_path / "h.png", renderer="povray")
