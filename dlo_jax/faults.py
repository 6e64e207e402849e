"""Fault injection for the kill-and-resume tests: ``DLO_JAX_KILL_AT=n`` makes the process
SIGKILL itself at the n-th fault point it passes (points sit in the windows where a
killed run could leave half-written state: between a shard's files and its rename,
between the rename and the manifest, mid-epoch, between checkpoint files). Unset, a
point costs one environment lookup."""
from __future__ import annotations

import os
import signal

_passed = 0


def point() -> None:
    global _passed
    at = os.environ.get("DLO_JAX_KILL_AT")
    if not at:
        return
    _passed += 1
    if _passed == int(at):
        os.kill(os.getpid(), signal.SIGKILL)
