"""``phasedna worker``: descriptor workers without the HTTP server.

For a deployment that runs the API (``phasedna serve --workers 0``) and the computations apart,
e.g. on other machines sharing one PostgreSQL database, or to drain a queue once
(``--once``). Migrations run once at start-up; SIGINT or SIGTERM stops the workers, a job being
computed goes back to the queue uncounted.
"""

from __future__ import annotations

import argparse
import signal
import threading
from types import FrameType
from typing import Any

from service.commands import CliError, add_command, add_db_option


def register(subparsers: Any) -> None:
    parser = add_command(
        subparsers,
        "worker",
        run,
        "run descriptor workers on the job queue (no HTTP server)",
        "Compute the descriptors of queued meshes with N worker processes until "
        "stopped (SIGINT / SIGTERM), or drain the queue once with --once. Options "
        "override the PHASEDNA_* environment.",
    )
    add_db_option(parser, required=False)
    parser.add_argument(
        "--workers", type=int, metavar="N", help="worker processes (default PHASEDNA_WORKERS or 2)"
    )
    parser.add_argument(
        "--once", action="store_true", help="compute every claimable job in this process, then exit"
    )


def run(args: argparse.Namespace) -> int:
    from service.commands.migrate import migrate_database
    from service.commands.serve import settings_from_args
    from service.jobs.worker import run_worker, start_workers

    settings = settings_from_args(args)
    migrate_database(settings)  # once, before any worker starts
    if args.once:
        print(f"processed {run_worker(settings, once=True)} job attempts")
        return 0
    if settings.workers < 1:
        raise CliError("phasedna worker needs --workers N with N >= 1 (or --once)", status=2)
    stop = threading.Event()

    def on_signal(signum: int, frame: FrameType | None) -> None:
        stop.set()

    previous = {s: signal.signal(s, on_signal) for s in (signal.SIGTERM, signal.SIGINT)}
    pool = start_workers(settings, settings.workers)
    try:
        print(
            f"{settings.workers} descriptor worker(s) running; SIGTERM or Ctrl-C stops them",
            flush=True,
        )
        while not stop.wait(0.5):
            pass
    finally:
        pool.stop()
        for s, handler in previous.items():
            signal.signal(s, handler)
    return 0
