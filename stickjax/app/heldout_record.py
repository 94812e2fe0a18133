"""A joint fit record's held-out protocol, read back: what ``stickjax evaluate --refit drive``
needs to predict a new trial-leg (:func:`heldout_subject`; the prediction itself is
:func:`stickjax.app.fit_job.predict_heldout`)."""

from __future__ import annotations

from typing import Any

from stickjax.fit.drive import DriveLine
from stickjax.fit.joint import JointOptions
from stickjax.fit.param_paths import Subject


def heldout_subject(record: dict[str, Any], model, options_from: dict[str, Any] | None = None):
    """``(subject, level constraint, options, train RMSE, null)`` of a joint fit.json."""
    from stickjax.fit.constraints import Bounded
    from stickjax.fit.likelihood import LikelihoodSettings
    from stickjax.io.job_files import fit_commands
    from stickjax.solve.settings import RunSettings

    proto = record["heldout_protocol"]
    d = proto["drive"]
    origin = {"g_app5_ns": d["origin_ns"][0], "g_app6_ns": d["origin_ns"][1]}
    commands = fit_commands(proto.get("system", "fe"), origin)  # records before the leg fit: FE
    subject = Subject(model, commands, DriveLine(d["origin_ns"], d["angle_deg"], d["offset_ns"]))
    run = dict(proto["run"])
    options = JointOptions(
        run=RunSettings(**run), likelihood=LikelihoodSettings(**proto["likelihood"]), level_grid=proto["level_grid"]
    )
    return subject, Bounded(*proto["level_bounds_ns"]), options, proto["train_waveform_rmse_deg"], proto["null"]


__all__ = ["heldout_subject"]
