"""Figures (matplotlib, imported only when a figure is drawn)."""

from __future__ import annotations

from pathlib import Path

import numpy as np


def _pyplot():
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError as err:  # pragma: no cover - exercised only without the extra
        raise ImportError("stickjax figures need matplotlib: pip install 'stickjax[plot]'") from err
    return plt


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
    plt = _pyplot()
    t = arrays["t_ms"]
    if window_ms is None:
        window_ms = (max(t[0], t[-1] - 2000.0), t[-1])
    k = (t >= window_ms[0]) & (t <= window_ms[1])
    ts = t[k] / 1000.0
    fig, axes = plt.subplots(5, 1, figsize=(8, 9), sharex=True, constrained_layout=True)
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
    plt.close(fig)
