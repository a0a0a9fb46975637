"""``phasedna serve``: the HTTP API (uvicorn) plus N job-worker processes.

Start-up order: settings -> database migrations (once, here, so that workers never race on them)
-> worker processes -> HTTP server. SIGINT or SIGTERM stops the server gracefully (in-flight
requests finish), then the workers are stopped; queued jobs stay in the database and are resumed
at the next start.
"""

from __future__ import annotations

import argparse
import signal
import sys
from types import FrameType
from typing import TYPE_CHECKING, Any

from service.commands import CliError, add_command, add_db_option, command_settings

if TYPE_CHECKING:
    from service.settings import Settings


class _Terminated(Exception):
    """Raised by the SIGTERM handler once uvicorn has shut down."""


def register(subparsers: Any) -> None:
    parser = add_command(
        subparsers,
        "serve",
        run,
        "run the HTTP API and the descriptor workers",
        "Serve the phasedna HTTP API with N worker processes computing descriptors. "
        "Options override the PHASEDNA_* environment.",
    )
    parser.add_argument("--host", help="bind address (default PHASEDNA_HOST or 127.0.0.1)")
    parser.add_argument("--port", type=int, help="port (default PHASEDNA_PORT or 8000)")
    add_db_option(parser, required=False)
    parser.add_argument(
        "--workers",
        type=int,
        metavar="N",
        help="descriptor worker processes (default PHASEDNA_WORKERS or 2)",
    )
    parser.add_argument(
        "--processes",
        type=int,
        metavar="N",
        help="HTTP processes answering on the one port (default PHASEDNA_HTTP_PROCESSES or 1)",
    )
    parser.add_argument(
        "--log-level",
        default="info",
        choices=["critical", "error", "warning", "info", "debug"],
        help="uvicorn log level (default info)",
    )


def settings_from_args(args: argparse.Namespace) -> Settings:
    """``Settings`` from the environment with the command-line options on top (those the
    subcommand has: ``serve`` and ``worker`` share this)."""
    return command_settings(
        host=getattr(args, "host", None),
        port=getattr(args, "port", None),
        database_url=args.db,
        workers=args.workers,
        http_processes=getattr(args, "processes", None),
    )


def _on_sigterm(signum: int, frame: FrameType | None) -> None:
    raise _Terminated


def _serve_processes(settings: Settings, log_level: str, pool: Any) -> None:
    """``settings.http_processes`` HTTP processes until SIGINT or SIGTERM."""
    from service.api.processes import serve_processes

    signalled: list[int] = []  # a handler only appends: taking a lock there could deadlock
    signal.signal(signal.SIGTERM, lambda signum, _: signalled.append(signum))
    previous = signal.signal(signal.SIGINT, lambda signum, _: signalled.append(signum))
    try:
        serve_processes(settings, settings.http_processes, log_level, pool, lambda: bool(signalled))
    except OSError as exc:
        raise CliError(
            f"the server could not start on {settings.host}:{settings.port} ({exc.strerror}); "
            "choose another --port or stop the process using it"
        ) from exc
    finally:
        signal.signal(signal.SIGINT, previous)


def run(args: argparse.Namespace) -> int:
    from service.api.http_server import PhasednaServer, shutdown_hook, uvicorn_config
    from service.app import create_app
    from service.commands.migrate import migrate_database, open_storage
    from service.jobs.worker import start_workers

    settings = settings_from_args(args)
    migrate_database(settings)  # once, before any worker starts
    open_storage(settings).close()  # the database opens and its schema is current

    # uvicorn handles SIGINT/SIGTERM while serving and re-raises them afterwards with the
    # previous handlers: SIGINT -> KeyboardInterrupt, SIGTERM -> _Terminated, both caught below.
    previous = signal.signal(signal.SIGTERM, _on_sigterm)
    pool = None
    try:
        if settings.workers > 0:
            pool = start_workers(settings, settings.workers)
        if settings.http_processes > 1:
            _serve_processes(settings, args.log_level, pool)
            return 0
        app = create_app(settings, migrate=False)  # migrated above
        app.state.worker_pool = pool  # /healthz reports the workers' liveness
        server = PhasednaServer(uvicorn_config(app, settings, args.log_level), shutdown_hook(app))
        server.run()
        if not server.started:
            raise CliError(f"the server could not start on {settings.host}:{settings.port}")
    except (KeyboardInterrupt, _Terminated):
        pass
    finally:
        if pool is not None:
            pool.stop()
        signal.signal(signal.SIGTERM, previous)
        sys.stderr.flush()
    return 0
