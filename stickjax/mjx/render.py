"""Offscreen MuJoCo rendering of replayed poses (Knops et al. 2013 Fig. 9).

A frame of a :class:`stickjax.mjx.replay.ReplayResult` is put back on the MuJoCo body: the free
body's slides, yaw, pitch and roll from the replay, the hinges at their prescribed angles (the
replay holds them to within ``tracking_error_deg``). Rendering needs an OpenGL context; the
backends are tried in turn — the one ``MUJOCO_GL`` selects (not GLFW on a Linux machine
without a display), then EGL, then OSMesa — and
:func:`render_frames` raises :class:`RenderUnavailable` (with every backend's reason) where none
works, so callers can draw with matplotlib instead (:func:`stickjax.app.plotting.frame_strip_figure`).

MuJoCo is optional (``pip install 'stickjax[mjx]'``); ``import stickjax`` never imports it.
"""

from __future__ import annotations

import numpy as np

from stickjax.mjx.body import BodyGeometry, mjcf, model_to_joint_rad


class RenderUnavailable(RuntimeError):
    """No OpenGL context could be made for MuJoCo's offscreen renderer."""


def _backends(mujoco, width: int, height: int):
    """``(name, factory)`` for each OpenGL backend to try: the one ``MUJOCO_GL`` selects (not
    on a Linux machine without a display and without ``MUJOCO_GL``, where that would be GLFW,
    which cannot open a window there), then EGL, then OSMesa."""
    import os
    import sys

    def egl():
        from mujoco.egl import GLContext

        return GLContext(width, height)

    def osmesa():
        from mujoco.osmesa import GLContext

        return GLContext(width, height)

    headless = sys.platform.startswith("linux") and not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))
    out = []
    if os.environ.get("MUJOCO_GL") or not headless:
        out.append((f"MUJOCO_GL={os.environ.get('MUJOCO_GL', '')}", lambda: mujoco.GLContext(width, height)))
    return out + [("egl", egl), ("osmesa", osmesa)]


def make_gl_context(model, width: int, height: int):
    """The first OpenGL backend in which MuJoCo can make its rendering context for ``model``:
    ``(gl_context, mjr_context, backend name)``."""
    from stickjax.mjx.replay import import_mujoco

    mujoco, _ = import_mujoco()
    reasons = []
    for name, factory in _backends(mujoco, width, height):
        ctx = None
        try:
            ctx = factory()
            ctx.make_current()
            con = mujoco.MjrContext(model, mujoco.mjtFontScale.mjFONTSCALE_100)
            return ctx, con, name
        except Exception as err:  # each backend fails in its own way (ImportError, GLError, FatalError)
            reasons.append(f"{name}: {type(err).__name__}: {err}".strip())
            if ctx is not None:
                try:
                    ctx.free()
                except Exception:  # noqa: S110 - a context that never worked may not free cleanly
                    pass
    raise RenderUnavailable("no OpenGL context for MuJoCo's renderer (" + "; ".join(reasons) + ")")


def pose_qpos(model, result, angles_deg: np.ndarray, geometry: BodyGeometry, b: int, f: int) -> np.ndarray:
    """``qpos`` of the MuJoCo body at frame ``f`` of scenario ``b``: the hinges at the
    prescribed ``angles_deg[b, f]``, the thorax rotated by the replay's yaw, pitch and roll and
    translated so that its centre is where the replay recorded it."""
    from stickjax.mjx.replay_engine import hinge_qpos_addresses, import_mujoco

    mujoco, _ = import_mujoco()
    data = mujoco.MjData(model)
    q = data.qpos
    hinges = model_to_joint_rad(angles_deg[b, f, :, 0], angles_deg[b, f, :, 1], angles_deg[b, f, :, 2], geometry)
    q[hinge_qpos_addresses(model)] = hinges.reshape(-1)
    pitch = 0.0 if result.pitch_deg is None else result.pitch_deg[b, f]
    roll = 0.0 if result.roll_deg is None else result.roll_deg[b, f]
    for name, deg in (("yaw", result.heading_deg[b, f]), ("pitch", pitch), ("roll", roll)):
        q[model.jnt_qposadr[model.joint(f"body_{name}").id]] = np.deg2rad(deg)
    mujoco.mj_kinematics(model, data)  # slides at 0: where the rotation alone puts the centre
    shift = np.array([result.x_mm[b, f], result.y_mm[b, f], result.height_mm[b, f]])
    shift = shift - data.site_xpos[model.site("thorax_centre").id]
    for axis, name in enumerate("xyz"):
        q[model.jnt_qposadr[model.joint(f"body_{name}").id]] = shift[axis]
    return q.copy()


def render_frames(
    result,
    angles_deg: np.ndarray,
    geometry: BodyGeometry,
    b: int,
    frames,
    width: int = 320,
    height: int = 240,
    distance_mm: float = 70.0,
    elevation_deg: float = -50.0,
) -> tuple[list[np.ndarray], str]:
    """RGB images (``uint8 [height, width, 3]``) of scenario ``b`` at ``frames``, seen from
    behind and above the body (the camera follows its centre and heading); returns
    ``(images, backend)``. Raises :class:`RenderUnavailable` where no OpenGL context can be made.
    """
    from stickjax.mjx.replay import import_mujoco

    mujoco, _ = import_mujoco()
    model = mujoco.MjModel.from_xml_string(mjcf(geometry))
    model.vis.global_.offwidth = max(int(model.vis.global_.offwidth), width)
    model.vis.global_.offheight = max(int(model.vis.global_.offheight), height)
    ctx, con, backend = make_gl_context(model, width, height)
    try:
        mujoco.mjr_setBuffer(mujoco.mjtFramebuffer.mjFB_OFFSCREEN, con)
        scene = mujoco.MjvScene(model, maxgeom=500)
        option = mujoco.MjvOption()
        camera = mujoco.MjvCamera()
        camera.type = mujoco.mjtCamera.mjCAMERA_FREE
        camera.distance = distance_mm
        camera.elevation = elevation_deg
        data = mujoco.MjData(model)
        viewport = mujoco.MjrRect(0, 0, width, height)
        images = []
        for f in frames:
            data.qpos[:] = pose_qpos(model, result, angles_deg, geometry, b, int(f))
            mujoco.mj_forward(model, data)
            camera.lookat[:] = data.site_xpos[model.site("thorax_centre").id]
            camera.azimuth = float(result.heading_deg[b, int(f)])  # look along the heading
            mujoco.mjv_updateScene(model, data, option, None, camera, mujoco.mjtCatBit.mjCAT_ALL, scene)
            mujoco.mjr_render(viewport, scene, con)
            rgb = np.empty((height, width, 3), np.uint8)
            mujoco.mjr_readPixels(rgb, None, viewport, con)
            images.append(rgb[::-1].copy())
        con.free()
    finally:
        ctx.free()
    return images, backend


__all__ = ["RenderUnavailable", "make_gl_context", "pose_qpos", "render_frames"]
