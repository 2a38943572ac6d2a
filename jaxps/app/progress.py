"""Where ``jaxps run`` reports: a progress bar with ETA (tqdm) on a terminal, one plain
line per chunk of tasks otherwise (a log, a pipe), nothing with ``--quiet``."""

from __future__ import annotations

import contextlib
import sys


class Progress:
    """Lines and progress bars of one run.

    Args:
        mode: "bar" (tqdm, for a terminal), "lines" (one line per chunk) or "quiet".
        stream: where to write (default ``sys.stdout``).
    """

    def __init__(self, mode: str, stream=None):
        if mode not in ("bar", "lines", "quiet"):
            raise ValueError(f"progress mode must be 'bar', 'lines' or 'quiet', got {mode!r}")
        self.mode, self._stream, self._bar = mode, stream, None

    @classmethod
    def for_stream(cls, quiet: bool, stream=None) -> Progress:
        """Quiet, or a bar where ``stream`` (default stdout) is a terminal, else lines."""
        stream = sys.stdout if stream is None else stream
        if quiet:
            return cls("quiet", stream)
        isatty = getattr(stream, "isatty", None)
        return cls("bar" if isatty is not None and isatty() else "lines", stream)

    @property
    def stream(self):
        return sys.stdout if self._stream is None else self._stream

    def say(self, text: str) -> None:
        """One line (above the bar while one is shown); flushed, so that a closed or full
        output fails here, as an OSError, not at exit."""
        if self.mode == "quiet":
            return
        if self._bar is not None:
            self._bar.write(text, file=self.stream)
        else:
            print(text, file=self.stream)
        self.stream.flush()

    def chunk_line(self, text: str) -> None:
        """A chunk's line: said in "lines" mode (the bar shows the chunk otherwise)."""
        if self.mode == "lines":
            self.say(text)

    @contextlib.contextmanager
    def bar(self, label: str, total: int, done: int = 0):
        """Within ``with``: a bar over ``total`` tasks from ``done`` ("bar" mode); yields
        ``update(done, postfix)``, a no-op in the other modes."""
        if self.mode != "bar":
            yield lambda done, postfix="": None
            return
        from tqdm import tqdm

        bar = tqdm(total=total, initial=done, desc=label, unit="task", file=self.stream,
                   leave=True)
        self._bar = bar

        def update(now: int, postfix: str = "") -> None:
            bar.set_postfix_str(postfix, refresh=False)
            bar.update(now - bar.n)
            self.stream.flush()

        try:
            yield update
        finally:
            self._bar = None
            bar.close()
