"""What SIGINT and SIGTERM do to a run: the first one says at once, in one line on stderr,
when the run stops and how to stop it now; a second one stops it within seconds, the
last checkpoint kept. Runs of ``jaxps run planar-arm --quick`` and of the tiny experiment
(``_tiny_cli.py``) in subprocesses; the notice's estimate on a clock of the test's."""

import os
import queue
import signal
import subprocess
import sys
import threading
import time

import pytest

from jaxps.app import workflow

TINY_CLI = os.path.join(os.path.dirname(os.path.abspath(__file__)), "_tiny_cli.py")
PROMPT_S = 2.0  # a notice comes within this of its signal


class Lines:
    """The lines of a subprocess's stdout and stderr as they come, with their times."""

    def __init__(self, proc):
        self.proc, self.lines, self.err = proc, queue.Queue(), []
        for name in ("stdout", "stderr"):
            threading.Thread(target=self._read, args=(name,), daemon=True).start()

    def _read(self, name):
        for line in getattr(self.proc, name):
            if name == "stderr":
                self.err.append(line.rstrip("\n"))
            self.lines.put((name, time.monotonic(), line.rstrip("\n")))

    def wait(self, stream: str, start: str, timeout: float) -> tuple[float, str]:
        """(time, line) of the next line of ``stream`` that starts with ``start``."""
        deadline = time.monotonic() + timeout
        while (left := deadline - time.monotonic()) > 0:
            try:
                name, at, line = self.lines.get(timeout=left)
            except queue.Empty:
                break
            if name == stream and line.startswith(start):
                return at, line
        raise AssertionError(f"no {stream} line {start!r} in {timeout} s; stderr: {self.err}")


def run(args, env=None):
    return subprocess.Popen([sys.executable, *args], text=True, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, env={**os.environ, **(env or {})})


def test_the_notice_says_when_the_chunk_in_flight_ends(tmp_path):
    now = [100.0]
    stops = workflow._StopSignals(clock=lambda: now[0])
    kept = workflow._Kept(tmp_path, 6, reference=True)
    (tmp_path / "checkpoint.npz").touch()
    assert stops.notice(signal.SIGINT) == (
        "jaxps: stopping after the first chunk (compiling or running it: its time is not "
        "known yet); Ctrl-C again stops now (no chunk has finished yet)")
    now[0], kept.learners = 130.0, 2
    stops.check(kept)  # the first chunk: 30 s, its compile included
    now[0] = 140.0
    assert stops.notice(signal.SIGINT) == (
        "jaxps: stopping after this chunk (about 20 s or less); Ctrl-C again stops now "
        "(checkpoint of task 2 of 6 kept)")
    now[0], kept.learners = 142.0, 4
    stops.check(kept)  # 12 s
    now[0] = 145.0
    assert stops.notice(signal.SIGTERM) == (
        "jaxps: stopping after this chunk (about 9 s); a second SIGTERM stops now "
        "(checkpoint of task 4 of 6 kept)")
    now[0] = 170.0  # longer than the last one
    assert "(about 1 s)" in stops.notice(signal.SIGINT)
    stops.requested = True
    with pytest.raises(workflow.Interrupted, match="interrupted after task 4 of 6"):
        stops.check(kept)


def test_the_line_of_a_run_stopped_at_once_names_its_checkpoint(tmp_path, monkeypatch,
                                                                  capsys):
    def exit_now(status):
        raise SystemExit(status)

    stops = workflow._StopSignals()
    kept = workflow._Kept(tmp_path, 6, reference=True)
    (tmp_path / "checkpoint.npz").touch()
    stops._stop_now()  # outside ``with``: the run has stopped by itself
    kept.learners = 4
    stops.check(kept)
    stops._inside = True
    monkeypatch.setattr(workflow.os, "_exit", exit_now)
    with pytest.raises(SystemExit) as status:
        stops._stop_now()
    assert status.value.code == 130
    assert capsys.readouterr().err == ("jaxps: interrupted after task 4 of 6 (checkpoint of "
                                       "task 4 of 6 kept), at once; continue with --resume\n")


def test_sigint_to_the_main_job_says_at_once_and_a_second_stops_it(tmp_path):
    proc = run(["-m", "jaxps", "run", "planar-arm", "--quick", "--out", str(tmp_path / "run")])
    lines = Lines(proc)
    try:
        lines.wait("stdout", "jaxps run planar-arm --quick:", timeout=240)
        sent = time.monotonic()
        proc.send_signal(signal.SIGINT)  # while it builds, compiles or runs its first chunk
        at, notice = lines.wait("stderr", "jaxps: stopping after", timeout=30)
        assert at - sent < PROMPT_S, notice
        assert "; Ctrl-C again stops now (" in notice
        sent = time.monotonic()
        proc.send_signal(signal.SIGINT)
        proc.wait(timeout=60)
    finally:
        proc.kill()
    assert time.monotonic() - sent < 10 and proc.returncode == 130, lines.err
    time.sleep(0.2)  # the readers take the last lines
    assert len(lines.err) == 2 and lines.err[0] == notice, lines.err
    assert lines.err[1].startswith("jaxps: interrupted ") and "Traceback" not in lines.err[1]


def test_a_second_signal_stops_a_run_that_waits_on_a_chunk(tmp_path):
    """SIGTERM, then SIGINT in the first chunk (~15 s of sleeps in the rollouts' host
    callback, where the main thread cannot stop): the process ends within seconds, not at
    the chunk's end, and has written nothing."""
    out = tmp_path / "run"
    proc = run([TINY_CLI, "run", "tiny", "--out", str(out)], env={"JAXPS_TEST_SLEEP": "0.4"})
    lines = Lines(proc)
    try:
        lines.wait("stdout", "  compiled a chunk of 2 tasks", timeout=240)
        time.sleep(0.5)
        sent = time.monotonic()
        proc.send_signal(signal.SIGTERM)
        at, notice = lines.wait("stderr", "jaxps: stopping after", timeout=30)
        assert at - sent < PROMPT_S, notice
        assert notice == ("jaxps: stopping after the first chunk (compiling or running it: its "
                          "time is not known yet); a second SIGTERM stops now (no chunk has "
                          "finished yet)")
        sent = time.monotonic()
        proc.send_signal(signal.SIGINT)
        proc.wait(timeout=60)
    finally:
        proc.kill()
    assert proc.returncode == 130, lines.err
    assert time.monotonic() - sent < workflow._StopSignals.GRACE_S + 4, lines.err
    time.sleep(0.2)
    assert lines.err == [notice, "jaxps: interrupted at once, before a chunk finished; "
                                 "nothing new kept"]
    assert not (out / "checkpoint.npz").exists()
    assert not [p for p in os.listdir(out) if p.endswith(".tmp")]
