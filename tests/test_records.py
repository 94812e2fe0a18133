"""Every record names the commit that made it (stickjax.app.records)."""

import json
import subprocess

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


def test_versions_name_stickjax_and_the_fitter():
    v = versions()
    assert v["stickjax"] != "unknown" and "optimistix" in v
