"""Remake a cross-validation's table (``cv.json``, ``cv.csv``, ``cv.md``, ``cv.png``) from its
folds' ``fit.json``, without fitting again: ``python studies/cv_table.py FOLDER CONFIG [--set K=V ...]``
with the job file and overrides the CV ran with (they give the fold order)."""

from __future__ import annotations

import argparse
from pathlib import Path

from stickjax.app.cv_job import rebuild
from stickjax.io.job_files import load_fit_job


def main() -> None:
    ap = argparse.ArgumentParser(description=(__doc__ or "").split("\n\n")[0])
    ap.add_argument("folder")
    ap.add_argument("config")
    ap.add_argument("--set", action="append", default=[])
    args = ap.parse_args()
    cv = rebuild(load_fit_job(args.config, args.set), Path(args.folder))
    print((Path(args.folder) / "cv.md").read_text())
    print(f"{len(cv.rows)} rows")


if __name__ == "__main__":
    main()
