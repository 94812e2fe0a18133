"""The schema of fit job files (``configs/fit_*.toml``): :class:`FitFile` and its tables, built
like every other file model of :mod:`stickjax.io.schema` (strict, ``extra="forbid"``, generated
from the library's own option classes)."""

from __future__ import annotations

from typing import Annotated, Any, Literal

from pydantic import BaseModel, BeforeValidator, Field, model_validator

from stickjax.fit.joint import JointOptions
from stickjax.fit.likelihood import LikelihoodSettings
from stickjax.io.schema import TABLE, JobFile, NonNegative, Positive, table_from

_FitOptionsTable = table_from("_FitOptionsTable", JointOptions, skip=("run", "likelihood"))
LikelihoodTable = table_from("LikelihoodTable", LikelihoodSettings)

LEGS = ("LF", "LM", "LH", "RF", "RM", "RH")


def _trial_leg(value: str) -> str:
    name, sep, leg = value.rpartition(":")
    if not sep or not name:
        raise ValueError(f"'{value}' must be TRIAL:LEG, e.g. Animal12_110415_00_32:RM")
    if leg not in LEGS:
        raise ValueError(f"'{value}': unknown leg '{leg}' (expected one of {', '.join(LEGS)})")
    return value


TrialLeg = Annotated[str, Field(min_length=1), BeforeValidator(_trial_leg)]


def _twice(values: list[str]) -> list[str]:
    return sorted({v for v in values if values.count(v) > 1})


class DataTable(BaseModel):
    """``[data]``: the trial-legs a fit sees, and those it holds out (``TRIAL:LEG``)."""

    model_config = TABLE
    root: str = ""  # "" = $STICKJAX_DATA, else ../shared/data
    fit: Annotated[list[TrialLeg], Field(min_length=1)]
    evaluate: list[TrialLeg] = []

    @model_validator(mode="after")
    def _each_once(self) -> DataTable:
        for key, values in (("fit", self.fit), ("evaluate", self.evaluate)):
            if _twice(values):
                raise ValueError(f"data.{key} names {', '.join(_twice(values))} twice")
        seen = sorted(set(self.fit) & set(self.evaluate))
        if seen:
            raise ValueError(
                f"{', '.join(seen)}: in both data.fit and data.evaluate (a held-out trial is never fitted)"
            )
        return self


class Bounds(BaseModel):
    model_config = TABLE
    lower: float
    upper: float


def _bounds(value: Any) -> Any:
    return {"lower": value[0], "upper": value[1]} if isinstance(value, list) and len(value) == 2 else value


class DriveTable(BaseModel):
    """``[drive]``: the start of the shared drive line (:class:`stickjax.fit.drive.DriveLine`)."""

    model_config = TABLE
    origin_ns: Annotated[list[NonNegative], Field(min_length=2, max_length=2)] = [0.2095, 0.1000]
    angle_deg: float = 0.0
    offset_ns: float = 0.0
    level_bounds_ns: Annotated[list[float], Field(min_length=2, max_length=2)] = [-0.15, 0.15]

    @model_validator(mode="after")
    def _bounds_order(self) -> DriveTable:
        lo, hi = self.level_bounds_ns
        if not lo < 0 < hi:
            raise ValueError(f"level_bounds_ns must satisfy lower < 0 < upper, got {self.level_bounds_ns}")
        return self


class FitTable(_FitOptionsTable):  # type: ignore[valid-type, misc]
    """``[fit]``: :class:`JointOptions` fields, the shared, per-trial and per-leg paths, the
    priors (path → σ of ln x) and the bounds of bounded paths."""

    shared: list[str] = []
    per_trial: list[str] = ["drive.level_ns"]
    #: one value per leg (LM, RM): the measurement model's "measurement.offset_deg" and
    #: "measurement.gain" (stickjax.fit.measurement; issue 33's variant b)
    per_leg: list[str] = []
    #: shared paths each leg scales by its own factor exp(σ η), partially pooled: η ~ N(0, 1),
    #: σ half-normal of scale pooling_sd (stickjax.fit.pooling; issue 33's variant c)
    pooled: list[str] = []
    pooling_sd: Positive = 0.25
    priors: dict[str, Positive] = {}
    bounds: dict[str, Bounds] = {}

    @model_validator(mode="before")
    @classmethod
    def _bounds_as_pairs(cls, data: Any) -> Any:
        if isinstance(data, dict) and isinstance(data.get("bounds"), dict):
            data = {**data, "bounds": {k: _bounds(v) for k, v in data["bounds"].items()}}
        return data

    @model_validator(mode="after")
    def _consistent(self) -> FitTable:
        problems = []
        for key in ("shared", "per_trial"):
            if _twice(getattr(self, key)):
                problems.append(f"fit.{key} names {', '.join(_twice(getattr(self, key)))} twice")
        stray_pooled = sorted(set(self.pooled) - set(self.shared))
        if stray_pooled:
            problems.append(f"fit.pooled names {', '.join(stray_pooled)}, which are not in fit.shared")
        both = sorted(set(self.shared) & set(self.per_trial))
        if both:
            problems.append(f"{', '.join(both)}: both shared and per trial; choose one")
        if not self.shared and not self.per_trial:
            problems.append("nothing to train: fit.shared and fit.per_trial are both empty")
        trained = set(self.shared) | set(self.per_trial) | set(self.per_leg)
        for key in ("priors", "bounds"):
            stray = sorted(set(getattr(self, key)) - trained)
            if stray:
                problems.append(f"fit.{key} names {stray}, which are not trained")
        stray = sorted(set(self.profile) - set(self.shared))
        if stray:
            problems.append(f"fit.profile names {stray}, which are not in fit.shared")
        bad = [p for p, b in self.bounds.items() if not b.lower < b.upper]
        if bad:
            problems.append(f"bounds of {bad} need lower < upper")
        if problems:
            raise ValueError("; ".join(problems))
        return self


class SyntheticTable(BaseModel):
    """``[synthetic]``: the model-generated reference used when the data are absent: truth =
    start × ``truth_factors`` (shared paths), one trial per ``data.fit`` entry at the drive
    levels ``levels_ns`` (default evenly spaced in [0, 0.03] nS), each ``duration_ms`` long (or
    ``durations_ms[i]``, e.g. the recorded trials' own lengths)."""

    model_config = TABLE
    truth_factors: dict[str, Positive] = {}
    levels_ns: list[float] = []
    noise_deg: NonNegative = 0.5
    duration_ms: Positive = 8000.0
    durations_ms: list[Positive] = []  # one per trial-leg (fit, then evaluate); [] = duration_ms for all
    seed: Annotated[int, Field(ge=0)] = 0


class FitFile(JobFile):
    """``configs/fit_*.toml`` (see ``configs/fit_fti.toml`` for every key, with comments)."""

    job: Literal["fit"]
    name: str | None = None
    system: Literal["fe", "leg"] = "fe"  # the FE system, or the three-joint leg stepping forward
    params: str
    data: DataTable
    drive: DriveTable = DriveTable()
    fit: FitTable  # type: ignore[valid-type]
    likelihood: LikelihoodTable = LikelihoodTable()  # type: ignore[valid-type]
    synthetic: SyntheticTable = SyntheticTable()

    @model_validator(mode="after")
    def _synthetic_of_trained(self) -> FitFile:
        if self.likelihood.gait_phase and self.system != "leg":
            raise ValueError("likelihood.gait_phase needs system = 'leg': the FE system has no stance")
        stray = sorted(set(self.synthetic.truth_factors) - set(self.fit.shared))
        if stray:
            raise ValueError(f"synthetic.truth_factors names {stray}, which are not in fit.shared")
        if self.synthetic.levels_ns and len(self.synthetic.levels_ns) != len(self.data.fit):
            raise ValueError(
                f"synthetic.levels_ns has {len(self.synthetic.levels_ns)} values, data.fit {len(self.data.fit)} trial-legs"
            )
        return self


__all__ = ["LEGS", "DataTable", "DriveTable", "FitFile", "FitTable", "LikelihoodTable", "SyntheticTable"]
