"""Joining a ``jax.distributed`` cluster for ``stickjax sweep`` and ``stickjax fit``.

A job runs as several processes — one per host or per GPU — that form one JAX cluster. Each
process is started with the same command line and learns three settings:

* the coordinator's address (``HOST:PORT``, the host of process 0),
* the number of processes,
* its own process id (0 … N − 1),

from ``--coordinator``, ``--num-processes`` and ``--process-id``; else from the environment
(``JAX_COORDINATOR_ADDRESS``, ``JAX_NUM_PROCESSES``, ``JAX_PROCESS_ID``); else, with
``--distributed`` under ``srun``, from SLURM's variables (JAX's own detection). ``--local-processes
N`` starts N processes on 127.0.0.1 itself (:func:`launch_local`), for one machine or a test.

CPU processes talk through gloo. Each process runs its share and the results are gathered
(:mod:`stickjax.fit.processes`); only process 0 writes the output folder. When a process dies
the others stop at their next gather with a clear error (exit status 1), and nothing is
written.
"""

from __future__ import annotations

import dataclasses
import os
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Callable, Mapping, Sequence

ENV = ("JAX_COORDINATOR_ADDRESS", "JAX_NUM_PROCESSES", "JAX_PROCESS_ID")


@dataclasses.dataclass(frozen=True)
class ClusterSettings:
    """How this process joins a cluster: ``None`` fields are found by JAX (SLURM);
    ``heartbeat_timeout_s`` is how long a silent process is waited for before the cluster
    gives up on it."""

    coordinator: str | None = None
    num_processes: int | None = None
    process_id: int | None = None
    heartbeat_timeout_s: int = 100
    initialization_timeout_s: int = 300

    def check(self) -> None:
        """Raise ``ValueError`` for an incomplete or inconsistent set of settings."""
        given = [self.coordinator is not None, self.num_processes is not None, self.process_id is not None]
        if any(given) and not all(given):
            raise ValueError(
                "a cluster needs all of --coordinator, --num-processes and --process-id (or "
                f"{', '.join(ENV)}), or none of them under srun"
            )
        if self.num_processes is not None and self.num_processes < 1:
            raise ValueError(f"--num-processes must be ≥ 1, got {self.num_processes}")
        if self.process_id is not None and self.num_processes is not None:
            if not 0 <= self.process_id < self.num_processes:
                raise ValueError(f"--process-id must lie in 0 … {self.num_processes - 1}, got {self.process_id}")
        if self.coordinator is not None and ":" not in self.coordinator:
            raise ValueError(f"--coordinator must be HOST:PORT, got '{self.coordinator}'")
        if self.heartbeat_timeout_s < 1:
            raise ValueError("--heartbeat-timeout-s must be ≥ 1")


def settings_from(args, environ: dict[str, str] | None = None) -> ClusterSettings | None:
    """The cluster this process should join (from the parsed flags, then the environment), or
    ``None`` to run as one process."""
    env = os.environ if environ is None else environ
    coordinator = args.coordinator or env.get("JAX_COORDINATOR_ADDRESS") or None
    num = args.num_processes if args.num_processes is not None else _int(env, "JAX_NUM_PROCESSES")
    pid = args.process_id if args.process_id is not None else _int(env, "JAX_PROCESS_ID")
    if args.coordinator is None and args.num_processes is None and args.process_id is None and not args.distributed:
        return None  # JAX_* variables alone do not make a cluster: --distributed or a flag does
    settings = ClusterSettings(coordinator, num, pid, args.heartbeat_timeout_s)
    settings.check()
    return settings


def _int(env, name: str) -> int | None:
    value = env.get(name)
    if value in (None, ""):
        return None
    try:
        return int(value)
    except ValueError as err:
        raise ValueError(f"{name} must be an integer, got '{value}'") from err


def join(settings: ClusterSettings) -> None:
    """``jax.distributed.initialize`` with ``settings`` (gloo collectives on the CPU)."""
    import jax

    jax.config.update("jax_cpu_collectives_implementation", "gloo")
    jax.distributed.initialize(
        settings.coordinator,
        settings.num_processes,
        settings.process_id,
        initialization_timeout=settings.initialization_timeout_s,
        heartbeat_timeout_seconds=settings.heartbeat_timeout_s,
    )


def abandon(message: str, log: Callable[[str], None]) -> None:
    """Leave the cluster at once after a lost peer: print ``message`` and exit with status 1,
    without JAX's shutdown barrier (which would wait for the dead process, then abort)."""
    log(message)
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(1)


def free_port() -> int:
    """A TCP port on 127.0.0.1 that nothing listens on now."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def child_env(environ: Mapping[str, str]) -> dict[str, str]:
    """The environment of a local cluster's processes: ``environ`` unbuffered, with one CPU
    device per process (a forced host device count is dropped; other XLA flags are kept)."""
    env = {**environ, "PYTHONUNBUFFERED": "1"}
    flags = [f for f in env.pop("XLA_FLAGS", "").split() if not f.startswith("--xla_force_host_platform_device_count")]
    if flags:
        env["XLA_FLAGS"] = " ".join(flags)
    return env


def launch_local(argv: Sequence[str], n: int, log: Callable[[str], None]) -> int:
    """Run ``stickjax ARGV`` as ``n`` processes on 127.0.0.1 and wait for them.

    Each child gets ``--coordinator 127.0.0.1:PORT --num-processes n --process-id i`` and one
    CPU device. When one exits with an error the others are given a moment to stop by
    themselves (they stop at their next gather), then stopped. Returns the exit status: 0 when
    all succeeded, else the first failure's (a signal counts as 1).
    """
    if n < 1:
        log("stickjax: error: --local-processes must be ≥ 1")
        return 2
    port = free_port()
    env = child_env(os.environ)
    children = []
    for i in range(n):
        cmd = [sys.executable, "-m", "stickjax.app.cli", *argv]
        cmd += ["--coordinator", f"127.0.0.1:{port}", "--num-processes", str(n), "--process-id", str(i)]
        children.append(subprocess.Popen(cmd, env=env))
    log(f"stickjax: started {n} local processes (pids {', '.join(str(c.pid) for c in children)}) on 127.0.0.1:{port}")

    def stop_all(*_):
        for c in children:
            if c.poll() is None:
                c.terminate()

    old = signal.signal(signal.SIGTERM, lambda *a: (stop_all(), sys.exit(143)))
    status = 0
    try:
        while any(c.poll() is None for c in children):
            bad = [c for c in children if c.poll() not in (None, 0)]
            if bad:
                status = status or 1
                deadline = time.monotonic() + 30.0
                while time.monotonic() < deadline and any(c.poll() is None for c in children):
                    time.sleep(0.2)
                stop_all()
                break
            time.sleep(0.2)
        for c in children:
            c.wait()
    except KeyboardInterrupt:
        stop_all()
        for c in children:
            c.wait()
        return 130
    finally:
        signal.signal(signal.SIGTERM, old)
    codes = [c.returncode for c in children]
    if any(codes):
        parts = [f"process {i}: {_exit_text(c)}" for i, c in enumerate(codes) if c]
        log(f"stickjax: error: the local cluster failed ({'; '.join(parts)}); nothing was written")
        first = next(c for c in codes if c)
        return first if first > 0 else 1
    return status


def _exit_text(code: int) -> str:
    if code < 0:
        try:
            return f"killed by {signal.Signals(-code).name}"
        except ValueError:
            return f"killed by signal {-code}"
    return f"exit status {code}"


def add_arguments(parser) -> None:
    """The cluster flags of ``stickjax sweep`` and ``stickjax fit``."""
    g = parser.add_argument_group("several processes (jax.distributed; see docs/fitting.md)")
    g.add_argument(
        "--local-processes", type=int, default=None, metavar="N", help="run as N processes on this machine (127.0.0.1)"
    )
    g.add_argument(
        "--distributed",
        action="store_true",
        help="join a cluster; settings from the flags below, else JAX_COORDINATOR_ADDRESS / JAX_NUM_PROCESSES / "
        "JAX_PROCESS_ID, else SLURM (srun)",
    )
    g.add_argument("--coordinator", default=None, metavar="HOST:PORT", help="address of process 0")
    g.add_argument("--num-processes", type=int, default=None, metavar="N", help="processes in the cluster")
    g.add_argument("--process-id", type=int, default=None, metavar="I", help="this process's id, 0 … N-1")
    g.add_argument(
        "--heartbeat-timeout-s",
        type=int,
        default=100,
        metavar="S",
        help="seconds a silent process is waited for (default 100)",
    )


def child_argv(argv: Sequence[str]) -> list[str]:
    """``argv`` without ``--local-processes N`` (what each local child runs)."""
    out, skip = [], False
    for a in argv:
        if skip:
            skip = False
            continue
        if a == "--local-processes":
            skip = True
            continue
        if a.startswith("--local-processes="):
            continue
        out.append(a)
    return out


__all__ = [
    "ClusterSettings",
    "abandon",
    "add_arguments",
    "child_argv",
    "free_port",
    "join",
    "launch_local",
    "settings_from",
]
