"""What every sub-command of :mod:`stickjax.app.cli` shares: messages, exit statuses, float64,
and joining a ``jax.distributed`` cluster (sweep and fit)."""

from __future__ import annotations

import argparse
import sys


def say(message: str) -> None:
    print(message, file=sys.stderr, flush=True)


def fail_job(message: str, code: int = 2) -> int:
    lines = message.splitlines() or [""]
    head = "stickjax: error: " if len(lines) == 1 else f"stickjax: error: {len(lines)} problems\n  "
    print(head + "\n  ".join(lines), file=sys.stderr)
    return code


def join_cluster(args: argparse.Namespace) -> int | None:
    """Join the cluster the flags or the environment name (sweep and fit); an exit status when
    that fails, else None. Called after the job file and the output folder are checked, so that
    bad input fails in every process before any of them waits for the others."""
    from stickjax.app.cluster import join, settings_from

    try:
        settings = settings_from(args)
    except ValueError as err:
        return fail_job(str(err))
    if settings is None:
        return None
    try:
        join(settings)
    except Exception as err:  # a coordinator that never answers, a port in use …
        return fail_job(f"could not join the cluster ({settings.coordinator or 'from SLURM'}): {err}", code=1)
    import jax

    say(f"stickjax: process {jax.process_index()} of {jax.process_count()} joined the cluster")
    return None


def is_writer() -> bool:
    """Whether this process writes the outputs (process 0; the only one without a cluster)."""
    import jax

    return jax.process_index() == 0


def enable_x64() -> None:
    import jax

    jax.config.update("jax_enable_x64", True)


def format_value(x, digits: int = 3, unit: str = "") -> str:
    """A measure rounded to what it means (``None`` as "n/a"); full precision stays in JSON."""
    if x is None:
        return "n/a"
    return f"{float(x):.{digits}f}{unit}"
