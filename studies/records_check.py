"""Check the committed records (``make records-check``).

Every JSON record under ``studies/results/`` and ``benchmarks/results/`` is listed with:

* the git commit that made it (``git_commit``), or "names no commit" where it has none;
* how many commits changed the library (``stickjax/``) after that commit: such a record is
  older than the code it describes, and a rerun may give other numbers;
* where it is cheap, its summary numbers re-derived from its inputs, without running anything:
  a cross-validation's table (``cv.json``) from its folds' fit records, and the coverage study's
  per-parameter and pooled coverage (``coverage.json``, ``coverage_lm.json``) from its data sets, and the
  remaining-failures study's classes (``random_parameters*_remaining.json``) from its sets
  (which must hold every remaining failure of its campaign), and each MJX replay benchmark's
  throughput (``"benchmark": "mjx_replay"``) from its batch, workload and run time.

Exits 1 when a re-derived number disagrees with the record; old and untraceable records are
listed, not failed (they are the team's to rerun).
"""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
FOLDERS = ("studies/results", "benchmarks/results")


def records(root: Path = ROOT) -> list[Path]:
    """The committed JSON records, sorted."""
    return sorted(p for folder in FOLDERS for p in (root / folder).rglob("*.json"))


def library_commits_since(commit: str, root: Path = ROOT) -> int | None:
    """Commits after ``commit`` that changed ``stickjax/`` (None if git does not know it)."""
    out = subprocess.run(
        ["git", "rev-list", "--count", f"{commit}..HEAD", "--", "stickjax"],
        cwd=root,
        capture_output=True,
        text=True,
    )
    return int(out.stdout.strip()) if out.returncode == 0 else None


def _same(a: Any, b: Any, rel: float = 1e-9) -> bool:
    if isinstance(a, (int, float)) and isinstance(b, (int, float)):
        return math.isclose(float(a), float(b), rel_tol=rel, abs_tol=1e-12)
    return a == b


def _name(path: Path) -> str:
    return str(path.relative_to(ROOT)) if path.is_relative_to(ROOT) else str(path)


def check_cv(path: Path) -> list[str]:
    """Each row of a cross-validation record against its fold's fit record: the held-out
    metrics and the T10 verdict. Returns the disagreements."""
    cv = json.loads(path.read_text())
    name = _name(path)
    problems = []
    for i, row in enumerate(cv["rows"]):
        fold = path.parent / f"fold_{i}" / "fit.json"
        if not fold.exists():
            problems.append(f"{name}: row {i}: {fold.name} of fold_{i} is missing")
            continue
        metrics = json.loads(fold.read_text())["metrics"][f"held out: {row['held_out']}"]
        for key in ("waveform_rmse_deg", "fti_min_error_deg", "fti_max_error_deg", "flexing_fraction_error"):
            if key in row and not _same(row[key], metrics[key]):
                problems.append(f"{name}: row {i} {key} = {row[key]}, its fold's record has {metrics[key]}")
        if "t10_met" in row and row["t10_met"] != metrics["t10_met"]["all"]:
            problems.append(f"{name}: row {i} t10_met = {row['t10_met']}, its fold's record has {metrics['t10_met']}")
    return problems


def coverage_from_datasets(record: dict[str, Any]) -> tuple[dict[str, float], float]:
    """Per-parameter and pooled coverage of the 90 % intervals over the data sets that ran."""
    covered: dict[str, list[bool]] = {}
    for ds in record["datasets"]:
        if not ds.get("ok"):
            continue
        for name, value in ds["values"].items():  # a per-trial value is named "path[trial-leg]"
            covered.setdefault(name.split("[")[0], []).append(bool(value["covered"]))
    per = {k: sum(v) / len(v) for k, v in covered.items()}
    everything = [c for v in covered.values() for c in v]
    return per, sum(everything) / len(everything)


def check_coverage(path: Path) -> list[str]:
    record = json.loads(path.read_text())
    name = _name(path)
    per, pooled = coverage_from_datasets(record)
    problems = [
        f"{name}: coverage_90[{k}] = {record['coverage_90'].get(k)}, its data sets give {v}"
        for k, v in per.items()
        if not _same(record["coverage_90"].get(k), v)
    ]
    if not _same(record["pooled_coverage_90"], pooled):
        problems.append(f"{name}: pooled_coverage_90 = {record['pooled_coverage_90']}, its data sets give {pooled}")
    return problems


def _study(name: str) -> Any:
    """A study module of this folder, imported by path (``studies/`` is not a package)."""
    import importlib.util

    spec = importlib.util.spec_from_file_location(name, ROOT / "studies" / f"{name}.py")
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def check_remaining(path: Path) -> list[str]:
    """The remaining-failures study (``studies/remaining_failures.py``): every remaining failure
    of its campaign's committed record is one of its sets (the study was run on that campaign,
    or on an earlier one with a weaker fallback, which leaves a superset), each set's class is
    what its two solvers' ``ok`` give, and the class counts are its sets'."""
    record = json.loads(path.read_text())
    name = _name(path)
    campaign = json.loads((ROOT / record["campaign_record"]).read_text())
    problems = []
    unexplained = {r["sample"] for r in campaign["remaining_failures"]} - {r["sample"] for r in record["sets"]}
    if unexplained:
        problems.append(
            f"{name}: remaining failures {sorted(unexplained)} of {record['campaign_record']} are not among its sets"
        )
    classify = _study("remaining_failures").classify  # the study's own rule
    counts: dict[str, int] = {}
    for r in record["sets"]:
        kind = classify(r["ok"]["tsit5"], r["ok"]["kvaerno5"])
        counts[kind] = counts.get(kind, 0) + 1
        if r["class"] != kind:
            problems.append(f"{name}: set {r['sample']} class = {r['class']!r}, its solvers' ok give {kind!r}")
    if record["classes"] != counts:
        problems.append(f"{name}: classes = {record['classes']}, its sets give {counts}")
    return problems


def named_record(relpath: str, commit: str | None) -> dict[str, Any] | None:
    """The committed record at ``relpath`` made by ``commit``: the working tree's where it names
    that commit; else a record of the same file name under ``studies/results`` that names it
    (one kept beside its successor, e.g. ``fit_fti_published/`` beside ``fit_fti/``); else the
    newest version in the history that does. ``None`` where none does."""
    current = json.loads((ROOT / relpath).read_text()) if (ROOT / relpath).is_file() else None
    if commit is None or (current is not None and current.get("git_commit") == commit):
        return current
    for other in sorted((ROOT / "studies" / "results").rglob(Path(relpath).name)):
        rec = json.loads(other.read_text())
        if rec.get("git_commit") == commit and (current is None or rec.get("job") == current.get("job")):
            return rec
    revs = subprocess.run(
        ["git", "log", "--format=%H", "--", relpath], cwd=ROOT, capture_output=True, text=True, check=False
    ).stdout.split()
    for rev in revs:
        shown = subprocess.run(["git", "show", f"{rev}:{relpath}"], cwd=ROOT, capture_output=True, text=True)
        if shown.returncode == 0 and json.loads(shown.stdout).get("git_commit") == commit:
            return json.loads(shown.stdout)
    return None


def check_period_reach(path: Path) -> list[str]:
    """The period-reach study (``studies/period_reach.py``): each trial-leg's summary (the
    levels that match its recorded period, the NLL there and at the fit) from the record's own
    scans and the fit record it names (at the commit it names, from the history where the fit
    was regenerated since)."""
    record = json.loads(path.read_text())
    fit = named_record(record["fit_record"], record.get("fit_record_git_commit"))
    if fit is None:
        return [
            f"{_name(path)}: its fit record {record['fit_record']} at {record.get('fit_record_git_commit')} is not in the history"
        ]
    again = _study("period_reach").trial_legs_of_record(record, fit)
    name = _name(path)
    return [
        f"{name}: trial_legs[{k!r}] differs from what its scans give"
        for k in record["trial_legs"]
        if not _same(record["trial_legs"][k], again.get(k))
    ]


def check_replay_throughput(path: Path) -> list[str]:
    """An MJX replay benchmark (``benchmarks/replay.py``): each row's body steps per second is
    ``batch × (frames − 1) × steps a frame / run time``, with frames and steps from the
    record's ``workload``, and its compile time is the first call's time less the run's."""
    import re

    record = json.loads(path.read_text())
    found = re.match(r"(\d+) frames x (\d+) steps", record.get("workload", ""))
    name = _name(path)
    if found is None:
        return [f"{name}: its workload does not say how many frames and steps"]
    frames, substeps = int(found.group(1)), int(found.group(2))
    out = []
    for row in record["rows"]:
        if "run_s_median" not in row:
            continue
        rate = row["batch"] * (frames - 1) * substeps / row["run_s_median"]
        if not _same(row["body_steps_per_s"], rate):
            out.append(f"{name}: batch {row['batch']}: body_steps_per_s {row['body_steps_per_s']} is not {rate}")
        if "compile_s" in row and not _same(row["compile_s"], row["first_call_s"] - row["run_s_median"], rel=1e-6):
            out.append(f"{name}: batch {row['batch']}: compile_s is not the first call less the run")
    return out


#: checks chosen by a record's ``benchmark`` field, for records of any file name
BENCHMARK_CHECKS = {"mjx_replay": check_replay_throughput}


def check_grip_sweep(path: Path) -> list[str]:
    """A grip sweep (``studies/grip_sweep.py``, merged or not): each setting's clauses met on
    every trial and its T11 verdict from its trials' clauses, the count of settings that meet
    every clause, and the choice by the study's own rule."""
    record = json.loads(path.read_text())
    study = _study("grip_sweep")
    name = _name(path)
    problems = []
    for i, s in enumerate(record["settings"]):
        met = {c: all(r["clauses"][c] for r in s["trials"].values()) for c in study.CLAUSES}
        if s["met_on_every_trial"] != met or s["t11_replay_met"] != all(met.values()):
            problems.append(f"{name}: setting {i} clauses differ from its trials'")
    n = sum(s["t11_replay_met"] for s in record["settings"])
    if record["n_settings_meeting_t11_replay"] != n:
        problems.append(f"{name}: n_settings_meeting_t11_replay = {record['n_settings_meeting_t11_replay']}, not {n}")
    if study.choose(record["settings"]) != record["chosen"]:
        problems.append(f"{name}: chosen is not what the study's rule picks from its settings")
    return problems


CHECKS = {
    "cv.json": check_cv,
    "grip_sweep.json": check_grip_sweep,
    "coverage.json": check_coverage,
    "coverage_lm.json": check_coverage,
    "random_parameters_remaining.json": check_remaining,
    "random_parameters_leg_remaining.json": check_remaining,
    "period_reach.json": check_period_reach,
}


def main(argv: list[str] | None = None) -> int:
    del argv
    failures: list[str] = []
    untraced, old = [], []
    for path in records():
        rel = path.relative_to(ROOT)
        try:
            record = json.loads(path.read_text())
        except json.JSONDecodeError as err:
            failures.append(f"{rel}: not JSON ({err})")
            continue
        commit = record.get("git_commit") if isinstance(record, dict) else None
        if not commit:
            untraced.append(str(rel))
        else:
            n = library_commits_since(commit)
            if n is None:
                old.append(f"{rel}: its commit {commit[:10]} is not in this history")
            elif n:
                old.append(f"{rel}: {n} library commits since its commit {commit[:10]}")
        check = CHECKS.get(path.name)
        if check is None and isinstance(record, dict):
            check = BENCHMARK_CHECKS.get(str(record.get("benchmark")))
        if check is not None:
            found = check(path)
            failures += found
            print(f"re-derived {rel}: {'agrees' if not found else f'{len(found)} disagreements'}")
    print(f"\n{len(untraced)} records name no commit (made before records carried one):")
    for r in untraced:
        print(f"  {r}")
    print(f"\n{len(old)} records are older than the library code:")
    for r in old:
        print(f"  {r}")
    if failures:
        print(f"\n{len(failures)} re-derived numbers disagree with their records:", file=sys.stderr)
        for f in failures:
            print(f"  {f}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
