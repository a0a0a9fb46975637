"""Failing doubles of the computing functions, installed through the test-only seam
``Settings.compute_module = "tests.service.faults"`` (``PHASEDNA_COMPUTE_MODULE``): every path
then runs :func:`compute` / :func:`render` below in its computing processes, which act on the
faults named in the mesh's name and otherwise compute as the service does.

A name carries ``[fault:<action>]`` markers, e.g. ``"crash[fault:segv].obj"``:

- ``segv``: the computing process kills itself with SIGSEGV;
- ``exit=<status>``: it exits at once (``os._exit``);
- ``sleep=<seconds>``: it hangs that long (past a timeout);
- ``memory``: it allocates far more than any machine has (a real ``MemoryError``);
- ``raise=<message>``: the solver fails (``RuntimeError``).
"""

from __future__ import annotations

import os
import re
import signal
import time
from typing import Any

import numpy as np

from service.jobs import compute as real
from service.render import tasks as real_render

FAULT = re.compile(r"\[fault:([a-z_]+)(?:=([^\]]*))?\]")


def faulty(name: str, *faults: str) -> str:
    """``name`` with ``[fault:...]`` markers before its suffix: ``faulty("a.obj", "segv")``."""
    stem, dot, suffix = name.rpartition(".")
    if not dot:
        stem, suffix = name, ""
    marks = "".join(f"[fault:{f}]" for f in faults)
    return f"{stem}{marks}{dot}{suffix}"


def act(name: str | None) -> None:
    """Do what the markers of ``name`` say, in order."""
    for action, arg in FAULT.findall(name or ""):
        if action == "segv":
            os.kill(os.getpid(), signal.SIGSEGV)
            time.sleep(10)  # the signal is delivered asynchronously
        elif action == "exit":
            os._exit(int(arg or 1))
        elif action == "sleep":
            time.sleep(float(arg))
        elif action == "memory":
            np.ones(2**50, dtype=np.uint8)  # a pebibyte
        elif action == "raise":
            raise RuntimeError(arg or "the eigensolver did not converge")
        else:
            raise AssertionError(f"unknown fault {action!r} in {name!r}")


def compute(mesh: Any, config: Any = None, *, name: str | None = None, **caps: Any) -> Any:
    """:func:`service.jobs.compute.compute` after the faults of ``name``."""
    act(name)
    return real.compute(mesh, config, name=name, **caps)


def render(data: bytes, filename: str, *args: Any) -> bytes:
    """:func:`service.render.tasks.render` after the faults of the stored mesh's name."""
    act(filename)
    return real_render.render(data, filename, *args)
