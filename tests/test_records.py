"""Every record names the commit that made it (stickjax.app.records)."""

import json
import subprocess
from pathlib import Path

import pytest
from conftest import ROOT

from stickjax.app.records import git_state, versions, write_json


def test_a_written_record_names_its_commit_and_whether_the_tree_was_dirty(tmp_path):
    head = subprocess.run(["git", "rev-parse", "HEAD"], cwd=ROOT, capture_output=True, text=True, check=True)
    write_json(tmp_path / "r.json", {"x": 1})
    rec = json.loads((tmp_path / "r.json").read_text())
    assert rec["x"] == 1 and rec["git_commit"] == head.stdout.strip()
    assert isinstance(rec["git_dirty"], bool)
    write_json(tmp_path / "s.json", {"git_commit": "given"})  # a record that names one keeps it
    assert json.loads((tmp_path / "s.json").read_text())["git_commit"] == "given"
    assert git_state(tmp_path) == {"git_commit": None, "git_dirty": None}  # not a checkout


def test_a_dirty_tree_names_its_changed_files(tmp_path):
    def git(*args):
        return subprocess.run(
            ["git", "-c", "user.name=t", "-c", "user.email=t@t", *args], cwd=tmp_path, capture_output=True, check=True
        )

    git("init", "-q")
    for name in ("code.py", "record.json"):
        (tmp_path / name).write_text("1\n")
    git("add", ".")
    git("commit", "-qm", "c")
    clean = git_state(tmp_path)
    assert clean["git_dirty"] is False and "git_dirty_paths" not in clean
    (tmp_path / "record.json").write_text("2\n")  # a record rewritten by an earlier job, say
    (tmp_path / "new.txt").write_text("untracked files do not count\n")
    dirty = git_state(tmp_path)
    assert dirty["git_dirty"] is True and dirty["git_dirty_paths"] == ["record.json"]


def test_a_commit_given_by_the_environment_is_recorded_as_such(tmp_path, monkeypatch):
    # a copy of a committed tree with stale git metadata (the GPU machine's) names its commit
    monkeypatch.setenv("STICKJAX_GIT_COMMIT", "abc1234")
    assert git_state(tmp_path) == {"git_commit": "abc1234", "git_dirty": False, "git_source": "STICKJAX_GIT_COMMIT"}
    write_json(tmp_path / "r.json", {"x": 1})
    assert json.loads((tmp_path / "r.json").read_text())["git_commit"] == "abc1234"


def test_versions_name_stickjax_and_the_fitter():
    v = versions()
    assert v["stickjax"] != "unknown" and "optimistix" in v


def _script(folder: str, name: str):
    """A study or benchmark script of the repository, imported as a module."""
    import importlib.util

    spec = importlib.util.spec_from_file_location(name, Path(ROOT) / folder / f"{name}.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def _records_check():
    return _script("studies", "records_check")


def test_the_committed_summaries_are_what_their_inputs_give():
    """make records-check: each cross-validation table from its folds' records, the coverage
    study's coverage from its data sets."""
    rc = _records_check()
    checked = [p for p in rc.records() if p.name in rc.CHECKS]
    assert any(p.name == "cv.json" for p in checked) and any(p.name == "coverage_lm.json" for p in checked)
    for path in checked:
        assert rc.CHECKS[path.name](path) == [], path


def test_records_check_catches_a_summary_edited_by_hand(tmp_path):
    import shutil

    rc = _records_check()
    cv = tmp_path / "cv_fti"
    shutil.copytree(f"{ROOT}/studies/results/cv_fti", cv)
    record = json.loads((cv / "cv.json").read_text())
    record["rows"][1]["t10_met"] = not record["rows"][1]["t10_met"]
    (cv / "cv.json").write_text(json.dumps(record))
    assert len(rc.check_cv(cv / "cv.json")) == 1
    cov = json.loads(open(f"{ROOT}/studies/results/coverage_lm.json").read())
    cov["pooled_coverage_90"] = 0.9
    (tmp_path / "coverage_lm.json").write_text(json.dumps(cov))
    assert any("pooled_coverage_90" in p for p in rc.check_coverage(tmp_path / "coverage_lm.json"))


def test_every_replay_benchmark_record_has_the_throughput_its_rows_give(tmp_path):
    """make records-check: body steps per second of every MJX replay benchmark record (the
    animal body's GPU record among them) from its batch, workload and run time; an edited
    throughput is caught."""
    rc = _records_check()
    paths = [p for p in rc.records() if json.loads(p.read_text()).get("benchmark") == "mjx_replay"]
    assert any(p.name == "replay_gpu_h100_animal.json" for p in paths) and len(paths) >= 5
    for path in paths:
        assert rc.check_replay_throughput(path) == [], path
    record = json.loads((rc.ROOT / "benchmarks" / "results" / "replay_gpu_h100_animal.json").read_text())
    record["rows"][-1]["body_steps_per_s"] = 2.0e6
    (tmp_path / "replay.json").write_text(json.dumps(record))
    assert len(rc.check_replay_throughput(tmp_path / "replay.json")) == 1


def test_the_remaining_failures_record_is_what_its_sets_give(tmp_path):
    """studies/remaining_failures.py: each set's class follows from which solver finished it,
    the counts from the sets; a class or a count edited by hand, or a remaining failure of the
    campaign that the study left out, is caught."""
    rc = _records_check()
    path = rc.ROOT / "studies" / "results" / "random_parameters_remaining.json"
    assert rc.check_remaining(path) == []
    edited = tmp_path / "random_parameters_remaining.json"
    record = json.loads(path.read_text())
    record["sets"][0]["class"] = "stiff" if record["sets"][0]["class"] != "stiff" else "neither"
    edited.write_text(json.dumps(record))
    problems = rc.check_remaining(edited)
    assert len(problems) == 1 and f"set {record['sets'][0]['sample']} class = " in problems[0], problems
    record = json.loads(path.read_text())
    record["classes"]["neither"] = record["classes"].get("neither", 0) + 1
    edited.write_text(json.dumps(record))
    assert any("classes = " in p for p in rc.check_remaining(edited))
    # a remaining failure of the campaign that the study never ran is caught (the committed
    # campaign has none left since the CVODE fallback: one is planted in a copy of it)
    record = json.loads(path.read_text())
    campaign = json.loads((rc.ROOT / record["campaign_record"]).read_text())
    first = record["sets"][0]["sample"]
    campaign["remaining_failures"] = [{"sample": first}]
    (tmp_path / "campaign.json").write_text(json.dumps(campaign))
    record["campaign_record"] = str(tmp_path / "campaign.json")
    record["sets"] = [r for r in record["sets"] if r["sample"] != first]
    record["classes"] = {k: sum(r["class"] == k for r in record["sets"]) for k in record["classes"]}
    record["classes"] = {k: v for k, v in record["classes"].items() if v}
    edited.write_text(json.dumps(record))
    assert any(f"remaining failures [{first}]" in p for p in rc.check_remaining(edited))


def test_a_grip_sweep_record_is_what_its_settings_give(tmp_path):
    """studies/grip_sweep.py (merged or not): a clause, the count or the choice edited by hand
    is caught."""
    rc = _records_check()
    path = rc.ROOT / "studies" / "results" / "grip_sweep_hold_gpu" / "grip_sweep.json"
    assert rc.check_grip_sweep(path) == []
    record = json.loads(path.read_text())
    edited = tmp_path / "grip_sweep.json"
    flipped = dict(
        record, chosen=record["settings"][0] if record["chosen"] != record["settings"][0] else record["settings"][1]
    )
    edited.write_text(json.dumps(flipped))
    assert any("chosen is not" in p for p in rc.check_grip_sweep(edited))
    trial = next(iter(record["settings"][0]["trials"].values()))
    trial["clauses"]["ok"] = not trial["clauses"]["ok"]
    edited.write_text(json.dumps(dict(record, n_settings_meeting_t11_replay=-1)))
    problems = rc.check_grip_sweep(edited)
    assert any("setting 0 clauses" in p for p in problems) and any("n_settings_meeting" in p for p in problems)


def _coverage_lm():
    return json.loads((Path(ROOT) / "studies" / "results" / "coverage_lm.json").read_text())


def test_t12_is_measured_as_written_with_the_shipped_job():
    """T12 asks for at least 20 synthetic data sets; the least-squares record has them, all
    finished, and its coverage is what its data sets give (make records-check)."""
    rec = _coverage_lm()
    assert rec["n_datasets"] >= 20 and rec["n_failed"] == 0 and rec["t12_measured"]
    assert _records_check().check_coverage(Path(ROOT) / "studies" / "results" / "coverage_lm.json") == []


@pytest.mark.xfail(
    strict=True,
    reason="T12 not met: pooled coverage 0.392 (94 of 240) over 20 data sets with the shipped least-squares "
    "job; per parameter 0.25-0.56, none within 0.75-0.98 (studies/results/coverage_lm.json, 2026-12-22)",
)
def test_t12_every_parameter_is_covered_75_to_98_percent():
    rec = _coverage_lm()
    assert all(0.75 <= c <= 0.98 for c in rec["coverage_90"].values()), rec["coverage_90"]


def test_the_all_trials_gpu_timing_is_read_from_the_jobs_time_stamped_log():
    """benchmarks/fit_all_gpu.py times each Adam step as the gap between the job's step lines
    (the first from the end of the period search) and takes the best finite loss of each line."""
    bench = _script("benchmarks", "fit_all_gpu")
    lines = [
        (2.0, "stickjax: joint fit of 30 values to 22 trial-legs (3 starts)"),
        (9.5, "start drive levels (period search): 0.04, 0.04"),
        (109.5, "[1/3] loss per start: 2560 2526 --"),
        (110.0, "[1/3] start 2: non-finite step (a trial-leg stopped oscillating); back to its best, half the step"),
        (184.5, "[2/3] loss per start: 2037 -- 1992"),
        (259.0, "[3/3] loss per start: -- -- --"),
    ]
    steps, best = bench.step_times(lines, 9.5)
    assert steps == [100.0, 75.0, 74.5]
    assert best == [2526.0, 1992.0, None]


@pytest.mark.parametrize("script, report", [("calibrate_fe", "exact_metrics_9s"), ("calibrate_leg", "exact")])
def test_the_calibration_jobs_write_their_record_with_the_commit(tmp_path, monkeypatch, script, report):
    """studies/calibrate_*.py name the commit they ran at in the record beside the parameter
    file they write (the calibration itself is replaced by a stand-in: minutes each)."""
    job = _script("studies", script)
    stand_in = {"best_loss": 1.5, "final_values": {"x": 2.0}, report: {}}
    monkeypatch.setattr(job, "calibrate", lambda steps, lr, log: ("model", {"x": "calibrated: stand-in"}, stand_in))
    monkeypatch.setattr(job, "params_to_toml", lambda model, provenance, header: "# stand-in\n")
    monkeypatch.setattr(job, "ROOT", tmp_path)
    monkeypatch.setattr(job, "OUT_PARAMS", tmp_path / "params.toml")
    monkeypatch.setattr(job, "OUT_RECORD", tmp_path / "results" / f"{script}.json")
    assert job.main(["--steps", "1"]) == 0
    record = json.loads((tmp_path / "results" / f"{script}.json").read_text())
    assert record["best_loss"] == 1.5 and record["git_commit"] == git_state()["git_commit"] is not None
