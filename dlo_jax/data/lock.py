"""An exclusive lock per cached artifact, so concurrent runs (a joblib multirun sharing the
cache) never write the same dataset or checkpoint at once: the second waits, then finds
the artifact complete and reuses it. ``flock`` is released by the OS when a process dies,
so a killed run never leaves a stale lock behind."""
from __future__ import annotations

import fcntl
import logging
from contextlib import contextmanager
from pathlib import Path

log = logging.getLogger(__name__)


@contextmanager
def exclusive(artifact: Path, what: str):
    artifact = Path(artifact)
    artifact.parent.mkdir(parents=True, exist_ok=True)
    path = artifact.parent / f".{artifact.name}.lock"
    with open(path, "a+") as f:
        try:
            fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            log.warning(f"{what}: another run holds {path}; waiting for it")
            fcntl.flock(f, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(f, fcntl.LOCK_UN)
