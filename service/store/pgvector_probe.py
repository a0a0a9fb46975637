"""Whether the PostgreSQL server's pgvector can run, found out without risking the server.

A pgvector library built for a newer CPU than the server's (``-march=native`` on an AVX-512
machine, run on one with AVX2 only) dies with an illegal instruction in the first statement
that parses a vector or builds an index. In PostgreSQL a backend killed by a signal makes the
postmaster end every session and run crash recovery, so asking the server itself is not an
option. The check therefore runs the library somewhere else:

- **A server on this machine** (reached by a Unix socket or a loopback address, its backend
  visible in ``/proc``): its binaries are found from the backend process (``/proc/<pid>/exe``,
  else the postmaster's command line, else the ``pg_config`` view), and a scratch cluster is
  made with them (``initdb`` into a temporary folder, as the server's own user when run as
  root) and driven in single-user mode (``postgres --single``: no port, no socket, gone when
  the statements end). It creates the extension and runs what the store does: vectors parsed
  and printed, a binary ``COPY`` out and in, an HNSW build, inserts into the graph, an index
  search, deletes and ``VACUUM``. A probe killed by ``SIGILL`` is a library built for
  instructions this CPU lacks; any other failure is named too. About 1 s; a success is
  remembered per (server binary, library checksum, CPU flags) in the user's cache folder, so the
  processes of one deployment probe once.
- **A server on another machine** cannot be probed from here without sending the statements
  to it, which is what must not happen: the check then only asks whether the extension is
  available (a catalogue read that runs no pgvector code) and logs that its library was not
  probed; that server's pgvector must be built for that server's CPU.

:func:`check_pgvector` raises :class:`PgvectorUnavailable`, whose message is one line naming
the cause and the fix.
"""

from __future__ import annotations

import hashlib
import ipaddress
import logging
import os
import shutil
import signal
import subprocess
import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from sqlalchemy import Engine

log = logging.getLogger(__name__)

#: What to do when pgvector cannot be used (the end of every refusal).
FIX = (
    'rebuild pgvector for this CPU (make OPTFLAGS="" with the server\'s pg_config, then make '
    "install) or set PHASEDNA_NEIGHBOR_BACKEND=exact"
)

#: Seconds each step of the probe (initdb, the single-user run) may take.
PROBE_TIMEOUT = 120.0

#: Changes whenever the probe's statements change (part of the cache key).
PROBE_VERSION = "1"

#: Vector length of the probe's rows: long enough that every vectorised loop runs its wide path.
PROBE_DIM = 100


def probe_sql(copy_file: Path) -> str:
    """The statements of the single-user run, one per line (``copy_file``: an absolute path
    for the binary ``COPY``); the last one prints :data:`PROBE_MARKER`."""
    return "\n".join(
        [
            "CREATE EXTENSION vector",
            "CREATE TABLE t (id integer PRIMARY KEY, v vector NOT NULL)",
            "INSERT INTO t SELECT i, ('[' || array_to_string(ARRAY(SELECT "
            f"sin(i * 0.37 + j)::real FROM generate_series(1, {PROBE_DIM}) j), ',') || ']')::vector "
            "FROM generate_series(1, 400) i",
            "SELECT count(*) FROM t WHERE length(v::text) > 0",
            f"COPY t TO '{copy_file}' (FORMAT binary)",
            "CREATE TABLE u (LIKE t)",
            f"COPY u FROM '{copy_file}' (FORMAT binary)",
            f"CREATE INDEX t_hnsw ON t USING hnsw ((v::vector({PROBE_DIM})) vector_l2_ops) "
            "WITH (m = 32, ef_construction = 200)",
            "INSERT INTO t SELECT id + 1000, v FROM u WHERE id <= 100",
            "DELETE FROM t WHERE id BETWEEN 200 AND 260",
            "VACUUM t",
            "SET enable_seqscan = off",
            f"SELECT id AS probe_nearest FROM t ORDER BY v::vector({PROBE_DIM}) <-> "
            f"(SELECT v FROM u WHERE id = 300)::vector({PROBE_DIM}) LIMIT 1",
            "",
        ]
    )


#: What the last statement prints when every statement ran (row 300 is nearest to itself).
PROBE_MARKER = 'probe_nearest = "300"'


class PgvectorUnavailable(RuntimeError):
    """The pgvector backend cannot run against this database; the message is one line naming
    the cause and the fix."""


@dataclass(frozen=True)
class LocalServer:
    """The installation of a PostgreSQL server on this machine.

    Attributes
    ----------
    bindir : Path
        Folder of its ``postgres`` and ``initdb``.
    library : Path or None
        Its ``vector.so``, when found (named in messages, checksummed for the cache).
    uid, gid : int
        Owner of the server process (the probe runs as this user when run as root).
    """

    bindir: Path
    library: Path | None
    uid: int
    gid: int


# -- this CPU -------------------------------------------------------------------------------
def cpu_flags() -> set[str]:
    """The instruction-set flags of this machine's CPU (``/proc/cpuinfo``; empty elsewhere)."""
    try:
        text = Path("/proc/cpuinfo").read_text()
    except OSError:
        return set()
    for line in text.splitlines():
        if line.startswith("flags"):
            return set(line.partition(":")[2].split())
    return set()


def cpu_summary() -> str:
    """This CPU's model and its widest vector instructions, e.g. ``AMD EPYC: AVX2, no AVX-512``."""
    model = ""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                model = line.partition(":")[2].strip()
                break
    except OSError:
        pass
    flags = cpu_flags()
    if "avx512f" in flags:
        isa = "AVX-512"
    elif "avx2" in flags:
        isa = "AVX2, no AVX-512"
    elif "avx" in flags:
        isa = "AVX, no AVX2"
    else:
        isa = "no AVX"
    return f"{model}: {isa}" if model else isa


# -- the server's installation --------------------------------------------------------------
def _is_local_host(host: str | None) -> bool:
    if not host or host.startswith("/") or host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def _proc_owner(pid: int) -> tuple[int, int] | None:
    try:
        status = Path(f"/proc/{pid}/status").read_text()
    except OSError:
        return None
    ids: dict[str, int] = {}
    for line in status.splitlines():
        key, _, rest = line.partition(":")
        if key in ("Uid", "Gid"):
            ids[key] = int(rest.split()[0])
    return (ids["Uid"], ids["Gid"]) if len(ids) == 2 else None


def _postgres_of_pid(pid: int) -> Path | None:
    """The ``postgres`` binary of backend ``pid``: its ``exe`` link, else the postmaster's
    first argument when absolute."""
    try:
        exe = Path(os.readlink(f"/proc/{pid}/exe"))
        if exe.name == "postgres" and exe.is_file():
            return exe
    except OSError:
        pass
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
        ppid = int(stat.rpartition(")")[2].split()[1])
        argv0 = Path(f"/proc/{ppid}/cmdline").read_bytes().split(b"\0")[0].decode()
    except (OSError, ValueError, IndexError):
        return None
    exe = Path(argv0)
    return exe if exe.is_absolute() and exe.name == "postgres" and exe.is_file() else None


def _library_of(bindir: Path) -> Path | None:
    pg_config = bindir / "pg_config"
    candidates = []
    if pg_config.is_file():
        try:
            out = subprocess.run(
                [str(pg_config), "--pkglibdir"], capture_output=True, text=True, timeout=30
            )
            if out.returncode == 0 and out.stdout.strip():
                candidates.append(Path(out.stdout.strip()) / "vector.so")
        except (OSError, subprocess.SubprocessError):
            pass
    candidates += [
        bindir.parent / "lib" / "postgresql" / "vector.so",
        bindir.parent / "lib" / "vector.so",
    ]
    return next((c for c in candidates if c.is_file()), None)


def _version_matches(bindir: Path, server_version: str) -> bool:
    try:
        out = subprocess.run(
            [str(bindir / "postgres"), "--version"], capture_output=True, text=True, timeout=30
        )
    except (OSError, subprocess.SubprocessError):
        return False
    # "postgres (PostgreSQL) 16.4 (Debian 16.4-1)" against server_version "16.4 (Debian 16.4-1)"
    found = next((w for w in out.stdout.split() if w[:1].isdigit()), None)
    return out.returncode == 0 and found is not None and found == server_version.split()[0]


def local_server(dbapi_conn: Any) -> LocalServer | None:
    """The installation of the server behind the psycopg connection ``dbapi_conn`` when it runs
    on this machine (its binaries found and of the server's version), else None."""
    info = dbapi_conn.info
    try:
        hostaddr = info.hostaddr or None  # the address connected to, when over TCP
    except Exception:  # noqa: BLE001 - a libpq too old to tell
        hostaddr = None
    if not _is_local_host(info.host) and not (hostaddr and _is_local_host(hostaddr)):
        return None
    cur = dbapi_conn.cursor()
    try:
        cur.execute("SELECT pg_backend_pid(), current_setting('server_version')")
        pid, version = cur.fetchone()
        bindir = None
        try:
            cmdline = Path(f"/proc/{pid}/cmdline").read_bytes()
        except OSError:
            cmdline = b""
        is_backend = b"postgres" in cmdline.split(b"\0")[0]  # its title, or the argv it kept
        if is_backend:
            exe = _postgres_of_pid(int(pid))
            bindir = exe.parent if exe is not None else None
        if bindir is None:  # the pg_config view: superusers (or where granted)
            cur.execute("SAVEPOINT probe_bindir")
            try:
                cur.execute("SELECT setting FROM pg_config WHERE name = 'BINDIR'")
                row = cur.fetchone()
                bindir = Path(row[0]) if row else None
                cur.execute("RELEASE SAVEPOINT probe_bindir")
            except Exception:  # noqa: BLE001 - no right to read it: treated as not found
                cur.execute("ROLLBACK TO SAVEPOINT probe_bindir")
    finally:
        cur.close()
    if bindir is None or not (bindir / "initdb").is_file():
        return None
    if not _version_matches(bindir, str(version)):
        return None
    owner = _proc_owner(int(pid)) if is_backend else None
    if owner is None:
        st = (bindir / "postgres").stat()
        owner = (st.st_uid, st.st_gid)
    return LocalServer(bindir, _library_of(bindir), owner[0], owner[1])


# -- the probe ------------------------------------------------------------------------------
def _cache_file(server: LocalServer) -> Path | None:
    """Where a success of the probe of ``server`` on this CPU is remembered."""
    h = hashlib.sha256(PROBE_VERSION.encode())
    try:
        exe = (server.bindir / "postgres").resolve()
        st = exe.stat()
        h.update(f"{exe}:{st.st_size}:{st.st_mtime_ns}".encode())
        if server.library is not None:
            h.update(hashlib.sha256(server.library.read_bytes()).digest())
        else:
            return None
    except OSError:
        return None
    h.update(" ".join(sorted(cpu_flags())).encode())
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "phasedna" / f"pgvector-ok-{h.hexdigest()[:32]}"


def _run_as(server: LocalServer) -> tuple[int, int] | None:
    """(uid, gid) the probe runs as when this process is root (PostgreSQL refuses to run as
    root): the server's own user, else ``nobody``; None when not root."""
    if os.geteuid() != 0:
        return None
    if server.uid != 0:
        return server.uid, server.gid
    import pwd

    entry = pwd.getpwnam("nobody")
    return entry.pw_uid, entry.pw_gid


def _run(
    cmd: list[str], folder: Path, who: tuple[int, int] | None, stdin: str | None = None
) -> subprocess.CompletedProcess[str]:
    env = {k: v for k, v in os.environ.items() if not k.startswith("PG")} | {"LC_ALL": "C"}
    # as ``who`` (the server refuses to run as root), without root's supplementary groups
    user, group = who if who is not None else (None, None)
    return subprocess.run(
        cmd,
        input=stdin,
        capture_output=True,
        text=True,
        timeout=PROBE_TIMEOUT,
        env=env,
        cwd=folder,
        user=user,
        group=group,
        extra_groups=None if who is None else [],
    )


def _signal_name(code: int) -> str:
    try:
        return signal.Signals(-code).name
    except ValueError:
        return f"signal {-code}"


def probe(server: LocalServer) -> str | None:
    """Run pgvector of ``server`` in a scratch cluster made with its binaries; None when every
    statement worked, else the failure as one line (without the fix). ``OSError`` when the
    scratch cluster cannot be made at all."""
    lib = str(server.library or server.bindir.parent / "lib")
    who = _run_as(server)
    folder = Path(tempfile.mkdtemp(prefix="phasedna-pgvector-probe-"))
    try:
        if who is not None:
            os.chown(folder, *who)
        data = folder / "data"
        init = _run(
            [
                str(server.bindir / "initdb"), "-D", str(data), "-A", "trust", "-U", "probe",
                "-E", "UTF8", "--locale=C", "--no-sync", "--no-instructions",
            ],
            folder, who,
        )  # fmt: skip
        if init.returncode != 0:
            tail = (init.stderr.strip().splitlines() or ["no output"])[-1]
            raise OSError(f"initdb of a scratch cluster failed: {tail}")
        run = _run(
            [
                str(server.bindir / "postgres"), "--single", "-D", str(data), "-F",
                "-c", "max_parallel_maintenance_workers=0", "-c", "maintenance_work_mem=64MB",
                "postgres",
            ],
            folder, who, probe_sql(data / "probe.copy"),
        )  # fmt: skip
    finally:
        shutil.rmtree(folder, ignore_errors=True)
    if run.returncode == -signal.SIGILL:
        return (
            f"pgvector's library {lib} stops with an illegal instruction on this CPU "
            f"({cpu_summary()}): it was built for a CPU with instructions this one lacks "
            "(a build with -march=native on an AVX-512 machine does this)"
        )
    if run.returncode < 0:
        return (
            f"pgvector's library {lib} crashed ({_signal_name(run.returncode)}) in a scratch "
            "cluster of the server's binaries"
        )
    errors = [ln for ln in (run.stderr + run.stdout).splitlines() if "ERROR:" in ln]
    if run.returncode != 0 or errors or PROBE_MARKER not in run.stdout:
        why = errors[0].split("ERROR:", 1)[1].strip() if errors else f"exit {run.returncode}"
        return f"pgvector fails in a scratch cluster of the server's binaries ({why})"
    return None


#: Outcome per (bindir, library) in this process: None (works) or the refusal.
_checked: dict[tuple[str, str], str | None] = {}


def probe_server(server: LocalServer, *, use_cache: bool = True) -> str | None:
    """:func:`probe` of ``server``, remembered in this process and (successes) on disk."""
    key = (str(server.bindir), str(server.library))
    if use_cache and key in _checked:
        return _checked[key]
    cache = _cache_file(server) if use_cache else None
    if cache is not None and cache.exists():
        _checked[key] = None
        return None
    outcome = probe(server)
    _checked[key] = outcome
    if outcome is None and cache is not None:
        try:
            cache.parent.mkdir(parents=True, exist_ok=True)
            cache.write_text(f"{server.bindir}\n{server.library}\n")
        except OSError:
            pass
    return outcome


def check_pgvector(engine: Engine, *, use_cache: bool = True) -> None:
    """Refuse the pgvector backend for ``engine``'s PostgreSQL server unless its ``vector``
    extension is available and (for a server on this machine) runs in a probe.

    Raises
    ------
    PgvectorUnavailable
        One line: the server lacks the extension, or its library fails the probe (an illegal
        instruction names this CPU), or the probe cannot be run on a local server.
    """
    if engine.dialect.name != "postgresql":
        raise PgvectorUnavailable(
            "neighbour backend 'pgvector' needs a PostgreSQL database; "
            f"PHASEDNA_DATABASE_URL names {engine.dialect.name}"
        )
    with engine.connect() as conn:
        available = conn.exec_driver_sql(
            "SELECT default_version FROM pg_available_extensions WHERE name = 'vector'"
        ).first()
        if available is None:
            raise PgvectorUnavailable(
                "neighbour backend 'pgvector' needs the vector extension, which the PostgreSQL "
                "server does not have: install pgvector on the server (built for its CPU) or "
                "set PHASEDNA_NEIGHBOR_BACKEND=exact"
            )
        server = local_server(conn.connection.dbapi_connection)
        conn.rollback()
    if server is None:
        log.warning(
            "pgvector on %s was not probed (the server is not on this machine): its library "
            "must be built for that server's CPU",
            engine.url.render_as_string(hide_password=True),
        )
        return
    try:
        failure = probe_server(server, use_cache=use_cache)
    except (OSError, subprocess.SubprocessError) as exc:
        raise PgvectorUnavailable(
            f"pgvector of the local PostgreSQL server ({server.bindir}) could not be probed "
            f"({exc}); fix that, or set PHASEDNA_NEIGHBOR_BACKEND=exact"
        ) from None
    if failure is not None:
        raise PgvectorUnavailable(f"neighbour backend 'pgvector' cannot run: {failure}; {FIX}")
