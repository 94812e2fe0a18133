"""Figures (matplotlib, imported only when a figure is drawn).

Every figure is a ``matplotlib.figure.Figure`` object drawn and saved directly, never through
``pyplot``: drawing one changes neither the user's backend (a notebook's, say) nor pyplot's
list of open figures."""

from __future__ import annotations

from pathlib import Path

import numpy as np


def figure_axes(*args, **kwargs):
    """``(figure, axes)`` as ``pyplot.subplots`` returns them, on a free-standing ``Figure``."""
    try:
        from matplotlib.figure import Figure
    except ImportError as err:  # pragma: no cover - exercised only without the extra
        raise ImportError("stickjax figures need matplotlib: pip install 'stickjax[plot]'") from err
    figure_keys = ("figsize", "constrained_layout", "dpi")
    fig = Figure(**{k: kwargs.pop(k) for k in figure_keys if k in kwargs})
    return fig, fig.subplots(*args, **kwargs)


def fe_figure(
    arrays: dict[str, np.ndarray], path: str | Path, title: str, window_ms: tuple[float, float] | None = None
):
    """Fig. 4-style figure of the FE system: γ, γ̇, flexor MN, extensor MN and CPG voltages.

    Args:
        arrays: ``Trajectory.to_numpy()`` output.
        path: PNG file to write.
        title: figure title (scenario name).
        window_ms: time window to show; default the last 2 s.
    """
    t = arrays["t_ms"]
    if window_ms is None:
        window_ms = (max(t[0], t[-1] - 2000.0), t[-1])
    k = (t >= window_ms[0]) & (t <= window_ms[1])
    ts = t[k] / 1000.0
    fig, axes = figure_axes(5, 1, figsize=(8, 9), sharex=True, constrained_layout=True)
    panels = [
        (arrays["fti_deg"], "γ (deg)", "k"),
        (arrays["fti_velocity_deg_s"] / np.rad2deg(1.0), "dγ/dt (rad/s)", "k"),
        (arrays["extensor_mn_v_mv"], "extensor MN (mV)", "tab:blue"),
        (arrays["flexor_mn_v_mv"], "flexor MN (mV)", "tab:red"),
    ]
    for ax, (y, label, colour) in zip(axes, panels):
        ax.plot(ts, y[k], color=colour, lw=0.8)
        ax.set_ylabel(label)
    axes[4].plot(ts, arrays["c5_v_mv"][k], color="tab:blue", lw=1.0, label="C5 (extension)")
    axes[4].plot(ts, arrays["c6_v_mv"][k], color="tab:red", lw=1.0, label="C6 (flexion)")
    axes[4].set_ylabel("CPG (mV)")
    axes[4].legend(loc="upper right", fontsize=8)
    axes[4].set_xlabel("time (s)")
    axes[0].set_title(title)
    fig.savefig(path, dpi=110)


def sweep_heatmap(
    path: str | Path, x: np.ndarray, y: np.ndarray, columns: dict[str, np.ndarray], x_label: str, y_label: str
):
    """Heatmaps of step period and flexion fraction over a 2-D grid (``x`` slowest); samples
    that do not oscillate or failed are blank."""
    xs, ys = np.unique(x), np.unique(y)
    fig, axes = figure_axes(1, 2, figsize=(10, 4), constrained_layout=True)
    for ax, (key, label) in zip(
        axes, [("period_ms", "step period (ms)"), ("flexion_time_fraction", "flexion time fraction")]
    ):
        z = np.full((ys.size, xs.size), np.nan)
        for xi, yi, v in zip(x, y, columns[key]):
            z[np.searchsorted(ys, yi), np.searchsorted(xs, xi)] = v
        im = ax.pcolormesh(xs, ys, z, shading="nearest", cmap="viridis")
        fig.colorbar(im, ax=ax, label=label)
        ax.set_xlabel(x_label)
        ax.set_ylabel(y_label)
        ax.set_title(label + " (blank: no oscillation or failed)", fontsize=9)
    fig.savefig(path, dpi=110)


def leg_figure(arrays: dict, path: str | Path, title: str, window_ms: tuple[float, float] | None = None):
    """Fig. 6-style figure of the leg: α, β and γ over time with stance (β < β_thrFE) shaded,
    and the protractor and retractor MNs."""
    t = arrays["t_ms"]
    if window_ms is None:
        window_ms = (t[0], t[-1])
    k = (t >= window_ms[0]) & (t <= window_ms[1])
    ts = t[k] / 1000.0
    fig, axes = figure_axes(5, 1, figsize=(9, 9), sharex=True, constrained_layout=True)
    panels = [
        ("thc_deg", "α ThC (deg)"),
        ("ctr_deg", "β CTr (deg)"),
        ("fti_deg", "γ FTi (deg)"),
        ("protractor_mn_v_mv", "protractor MN (mV)"),
        ("retractor_mn_v_mv", "retractor MN (mV)"),
    ]
    for ax, (key, label) in zip(axes, panels):
        ax.fill_between(ts, 0, 1, where=arrays["stance"][k] > 0, color="0.88", lw=0, transform=ax.get_xaxis_transform())
        ax.plot(ts, arrays[key][k], color="k", lw=0.8)
        ax.set_ylabel(label)
    axes[-1].set_xlabel("time (s); grey = stance (β < β_thrFE)")
    axes[0].set_title(title)
    fig.savefig(path, dpi=110)


def freeze_figure(arrays: dict, path: str | Path, title: str, command_ms: float, window_ms: float = 1000.0):
    """Fig. 8-style figure of a freeze (sideward) command: α with the PR network around the
    command — premotor IN1 and IN2, the protractor and retractor MNs, and the CPG pair C1, C2.
    Slot order of the PR arrays: premotor ``[IN2, IN1]``, CPG ``[C2, C1]`` (see stickjax.model.leg)."""
    t = arrays["t_ms"]
    k = (t >= command_ms - window_ms) & (t <= command_ms + window_ms)
    ts = t[k] / 1000.0
    fig, axes = figure_axes(5, 1, figsize=(9, 9), sharex=True, constrained_layout=True)
    panels = [
        ([("thc_deg", None, "α")], "α ThC (deg)"),
        ([("pr_premotor_v_mv", 1, "IN1"), ("pr_premotor_v_mv", 0, "IN2")], "premotor IN (mV)"),
        ([("protractor_mn_v_mv", None, "MN1 protractor")], "MN1 (mV)"),
        ([("retractor_mn_v_mv", None, "MN2 retractor")], "MN2 (mV)"),
        ([("pr_cpg_v_mv", 1, "C1"), ("pr_cpg_v_mv", 0, "C2")], "PR CPG (mV)"),
    ]
    for ax, (lines, label) in zip(axes, panels):
        ax.fill_between(ts, 0, 1, where=arrays["stance"][k] > 0, color="0.9", lw=0, transform=ax.get_xaxis_transform())
        for (key, col, name), colour in zip(lines, ("k", "tab:red")):
            y = arrays[key][k] if col is None else arrays[key][k, col]
            ax.plot(ts, y, color=colour, lw=0.8, label=name)
        if len(lines) > 1:
            ax.legend(loc="upper right", fontsize=8, frameon=False)
        ax.axvline(command_ms / 1000.0, color="tab:blue", lw=1.0, ls="--")
        ax.set_ylabel(label)
    axes[-1].set_xlabel("time (s); dashed = freeze command; grey = stance (β < β_thrFE)")
    axes[0].set_title(title)
    fig.savefig(path, dpi=110)


def body_paths_figure(result, labels: list[str], path: str | Path, title: str, step_period_s: float | None = None):
    """Body-centre trajectories in the plane (cf. Knops et al. 2013 Fig. 10), one line per
    scenario of a :class:`stickjax.mjx.replay.ReplayResult`, with a heading arrow every second;
    with ``step_period_s``, dots mark the body once per step (the stride path)."""
    import numpy as np

    fig, ax = figure_axes(figsize=(6.5, 6), constrained_layout=True)
    dt = result.t_s[1] - result.t_s[0]
    every = max(1, int(round(1.0 / dt)))
    for b, label in enumerate(labels):
        (line,) = ax.plot(result.x_mm[b], result.y_mm[b], lw=1.2, label=label + ("" if result.ok[b] else " (diverged)"))
        if step_period_s is not None:
            ts = np.arange(0.0, result.t_s[-1], step_period_s)
            xs, ys = np.interp(ts, result.t_s, result.x_mm[b]), np.interp(ts, result.t_s, result.y_mm[b])
            ax.plot(xs, ys, "o", ms=3, color=line.get_color())
        h = np.deg2rad(result.heading_deg[b, ::every])
        ax.quiver(
            result.x_mm[b, ::every],
            result.y_mm[b, ::every],
            np.cos(h),
            np.sin(h),
            color=line.get_color(),
            scale=25,
            width=0.004,
        )
    ax.plot([0], [0], "ko", ms=4)
    if step_period_s is not None:
        ax.text(0.01, 0.01, "dots: the body once per step", transform=ax.transAxes, fontsize=8)
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel("x (mm)")
    ax.set_ylabel("y (mm)")
    ax.legend(loc="best", fontsize=8)
    ax.set_title(title)
    fig.savefig(path, dpi=110)


def _top_view(ax, result, angles_deg, geometry, b: int, f: int, trail: bool = False) -> None:
    """Draw scenario ``b`` at frame ``f`` from above: thorax, legs (forward kinematics of
    :class:`stickjax.mjx.body.BodyGeometry`; driven middle legs red), feet on the ground black, and
    with ``trail`` the thorax centre's path so far."""
    import numpy as np

    from stickjax.mjx.body import LEGS

    g = geometry
    half = g.thorax_length_mm / 2.0
    x_mid = 0.5 * (g.coxa_x_mm[0] + g.coxa_x_mm[2])
    h = np.deg2rad(result.heading_deg[b, f])
    rot = np.array([[np.cos(h), -np.sin(h)], [np.sin(h), np.cos(h)]])
    origin = np.array([result.x_mm[b, f], result.y_mm[b, f]])

    def world(p):  # body frame → world; origin = thorax centre
        return origin + rot @ (np.asarray(p)[:2] - np.array([x_mid, 0.0]))

    if trail:
        ax.plot(result.x_mm[b, : f + 1], result.y_mm[b, : f + 1], color="tab:blue", lw=0.8)
    body = np.array([world([x_mid + half, 0.0]), world([x_mid - half, 0.0])])
    ax.plot(body[:, 0], body[:, 1], color="0.3", lw=4, solid_capstyle="round")
    for i, leg in enumerate(LEGS):
        k = g.pose_index(leg)
        left = leg[0] == "L"
        coxa = np.array([g.coxa_x_mm[k], g.coxa_y_mm[k] * (1 if left else -1), 0.0])
        a, be, ga = angles_deg[b, f, i]
        e = np.deg2rad(be - g.ctr_horizontal_deg)
        reach_knee = g.coxa_mm + g.femur_mm * np.cos(e)
        ar = np.deg2rad(a)
        knee = coxa + np.array([reach_knee * np.cos(ar), (1 if left else -1) * reach_knee * np.sin(ar), 0.0])
        foot = coxa + g.foot_offset_mm(a, be, ga, left=left)
        pts = np.array([world(coxa), world(knee), world(foot)])
        driven = leg[1] == "M"
        touching = bool(result.contact[b, f, i])
        ax.plot(pts[:, 0], pts[:, 1], color="tab:red" if driven else "0.6", lw=1.5 if driven else 1.0)
        ax.plot(*pts[-1], "o", ms=4 if touching else 2, color="k" if touching else "0.6")
    ax.set_aspect("equal")
    ax.set_xlim(origin[0] - 45, origin[0] + 45)
    ax.set_ylim(origin[1] - 35, origin[1] + 35)
    ax.tick_params(labelsize=6)


def frame_strip_figure(
    result, angles_deg, geometry, labels: list[str], path: str | Path, n_frames: int = 6, renderer: str = "auto"
) -> str:
    """Views of the body at ``n_frames`` evenly spaced moments of each scenario (cf. Knops et
    al. 2013 Fig. 9).

    ``renderer``: ``"mujoco"`` renders the replayed pose offscreen with MuJoCo
    (:func:`stickjax.mjx.render.render_frames`; raises :class:`stickjax.mjx.render.RenderUnavailable`
    without an OpenGL context), ``"matplotlib"`` draws top views from the replayed body pose
    and the leg angles with the forward kinematics of :class:`stickjax.mjx.body.BodyGeometry`, and
    ``"auto"`` (default) tries MuJoCo and draws with matplotlib where it cannot, saying why in
    the figure. Returns the renderer used: ``"mujoco (<backend>)"`` or ``"matplotlib"``.
    """
    import numpy as np

    if renderer not in ("auto", "mujoco", "matplotlib"):
        raise ValueError(f"renderer must be 'auto', 'mujoco' or 'matplotlib', got {renderer!r}")
    idx = np.linspace(0, result.t_s.size - 1, n_frames).astype(int)
    images, used, why = None, "matplotlib", ""
    if renderer != "matplotlib":
        from stickjax.mjx.render import RenderUnavailable, render_frames

        try:
            rendered = [render_frames(result, angles_deg, geometry, b, idx) for b in range(len(labels))]
            images = [imgs for imgs, _ in rendered]
            used = f"mujoco ({rendered[0][1]})"
        except RenderUnavailable as err:
            if renderer == "mujoco":
                raise
            why = str(err)
    n_b = len(labels)
    fig, axes = figure_axes(n_frames, n_b, figsize=(3.2 * n_b, 2.6 * n_frames), constrained_layout=True, squeeze=False)
    for b, label in enumerate(labels):
        for r, f in enumerate(idx):
            ax = axes[r, b]
            if images is not None:
                ax.imshow(images[b][r])
                ax.set_axis_off()
            else:
                _top_view(ax, result, angles_deg, geometry, b, f)
            ax.set_title(f"{label}\nt = {result.t_s[f]:.2f} s" if r == 0 else f"t = {result.t_s[f]:.2f} s", fontsize=8)
    if images is not None:
        fig.suptitle(f"MuJoCo renderings from behind the body; red = driven middle legs ({used})", fontsize=9)
    else:
        title = "top views: red = driven middle legs; black dot = foot on the ground"
        if why:
            title += "\n(matplotlib drawing: " + why[:150] + ("…" if len(why) > 150 else "") + ")"
        fig.suptitle(title, fontsize=9 if not why else 7)
    fig.savefig(path, dpi=100)
    return used


def replay_animation(
    result, angles_deg, geometry, labels: list[str], path: str | Path, frame_dt_s: float = 0.04, fps: int = 25
) -> int:
    """An animated GIF of the scenarios side by side, seen from above and following each body
    (thorax path in blue), one GIF frame every ``frame_dt_s`` of simulated time (the default
    plays in real time at ``fps`` = 25). Returns the number of GIF frames."""
    import numpy as np
    from matplotlib.animation import FuncAnimation, PillowWriter

    if not frame_dt_s > 0 or fps < 1:
        raise ValueError(f"need frame_dt_s > 0 and fps >= 1, got {frame_dt_s}, {fps}")
    step = max(int(round(frame_dt_s / float(result.t_s[1] - result.t_s[0]))), 1)
    frames = np.arange(0, result.t_s.size, step)
    n_b = len(labels)
    fig, axes = figure_axes(1, n_b, figsize=(3.6 * n_b, 3.2), constrained_layout=True, squeeze=False)

    def draw(f):
        for b, label in enumerate(labels):
            ax = axes[0, b]
            ax.clear()
            _top_view(ax, result, angles_deg, geometry, b, int(f), trail=True)
            ax.set_title(f"{label}\nt = {result.t_s[f]:.2f} s, heading {result.heading_deg[b, f]:.0f}°", fontsize=8)
        return []

    FuncAnimation(fig, draw, frames=frames, blit=False).save(str(path), writer=PillowWriter(fps=fps), dpi=70)
    return int(frames.size)


def sensitivity_heatmap(path: str | Path, result, title: str) -> None:
    """Heat map of ``∂ln m / ∂ln p`` (metrics × parameter values), symmetric colour scale
    clipped at 2 (a doubling of the parameter doubles the metric's e-folds); blank where the
    metric is 0 or the gradient is not finite."""
    from matplotlib.colors import SymLogNorm

    z = np.asarray(result.relative, float)
    n_par = len(result.parameters)
    fig, ax = figure_axes(1, 1, figsize=(max(8.0, 0.13 * n_par + 3), 0.45 * len(result.metric_names) + 3.2))
    im = ax.imshow(
        np.clip(z, -2, 2),
        aspect="auto",
        cmap="RdBu_r",
        norm=SymLogNorm(linthresh=1e-3, vmin=-2, vmax=2),
        interpolation="nearest",
    )
    ax.set_yticks(range(len(result.metric_names)), result.metric_names, fontsize=8)
    ax.set_xticks(range(n_par), result.parameters, rotation=90, fontsize=5)
    fig.colorbar(im, ax=ax, label="∂ln metric / ∂ln parameter", shrink=0.8)
    ax.set_title(title, fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
