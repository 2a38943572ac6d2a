"""How a ``jaxps run`` stops before its end (light: the CLI catches these without
importing JAX)."""

from __future__ import annotations


class RunStopped(Exception):
    """A run that stopped before its end: the message says why and what was kept;
    ``resumable``: whether ``--resume`` continues it."""

    def __init__(self, message: str, resumable: bool):
        super().__init__(message)
        self.resumable = resumable


class Interrupted(RunStopped):
    """SIGINT or SIGTERM: the last finished chunk is on disk (the CLI exits 130)."""


class OutputError(RunStopped):
    """An output could not be written: full disk, read-only, a vanished folder, a closed
    stdout (the CLI exits 2)."""
