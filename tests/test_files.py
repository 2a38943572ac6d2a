"""Damaged and crafted checkpoints and skill files, and two runs on one output folder: every
case is one ValueError naming what is wrong (or exit 2 with one line), nothing is
allocated from an untrusted header, nothing is written before the checks."""

import fcntl
import io as _io
import json
import os
import subprocess
import sys
import time
import zipfile

import jax
import numpy as np
import pytest
from _tiny import LEARNER, PARAMS

from jaxps import io
from jaxps.runner import make_batch, run_batch

RUN = {"run": "tiny", "chunk": 3}


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    """A valid checkpoint after 3 of 6 tasks (2 learners) and a valid skill file."""
    root = tmp_path_factory.mktemp("files")
    batch = make_batch(LEARNER, 0, 2, PARAMS)
    saved = {}

    def on_chunk(done, state, history):
        if done == 3:
            io.save_checkpoint(root / "checkpoint.npz", LEARNER, done, state, history, RUN)
            saved["state"] = state

    run_batch(LEARNER, batch, 3, progress=None, on_chunk=on_chunk)
    io.save_skill(root / "skill.npz", LEARNER, jax.tree.map(lambda x: x[0], saved["state"]))
    return root, batch


def rewrite(src, dst, change):
    """Copy an .npz with ``change(name, array) -> array | None`` (None drops it)."""
    with np.load(src) as data:
        arrays = {k: change(k, data[k]) for k in data.files}
    np.savez(dst, **{k: v for k, v in arrays.items() if v is not None})


def with_header(src, dst, key, edit):
    def change(name, arr):
        return np.asarray(edit(str(arr))) if name == key else arr

    rewrite(src, dst, change)


def npy_claiming(shape) -> bytes:
    """An .npy member whose header declares ``shape`` float64, with no data behind it."""
    buf = _io.BytesIO()
    np.lib.format.write_array_header_1_0(buf, {"descr": "<f8", "fortran_order": False,
                                               "shape": shape})
    return buf.getvalue()


def checkpoint_cases(root):
    """(label, writer(dst)) of malformed checkpoints derived from the valid one."""
    src = root / "checkpoint.npz"

    def header(edit):
        return lambda dst: with_header(src, dst, "header", edit)

    def header_field(field, value):
        def edit(text):
            h = json.loads(text)
            h[field] = value
            return json.dumps(h)
        return header(edit)

    def array(key, change):
        return lambda dst: rewrite(src, dst, lambda k, a: change(a) if k == key else a)

    def raw(mutate):
        def write(dst):
            dst.write_bytes(mutate(src.read_bytes()))
        return write

    def huge_member(dst):
        rewrite(src, dst, lambda k, a: a)
        with zipfile.ZipFile(dst, "a") as zf, pytest.warns(UserWarning, match="Duplicate name"):
            zf.writestr("state_0.npy", npy_claiming((10**13,)))  # a second member of the name

    cases = [(f"tasks_done={v!r}", header_field("tasks_done", v))
             for v in (30, 7, -10, 0, 6, "3", None, 2.5, True, 10**30)]
    cases += [("header [1]", header(lambda t: "[1]")), ("header no meta", header(
        lambda t: json.dumps({k: v for k, v in json.loads(t).items() if k != "meta"}))),
        ("deep JSON", header(lambda t: "[" * 100_000 + "]" * 100_000)),
        ("huge header", header(lambda t: json.dumps({"x": "a" * 100_000}))),
        ("not JSON", header(lambda t: t[:-5])), ("format", header_field("format", "other")),
        ("meta", header_field("meta", {"run": "else"})), ("meta list", header_field("meta", [1])),
        ("1e13 elements", huge_member)]
    for key in ("state_0", "state_2", "history_rollouts", "history_r_opt", "history_theta_opt"):
        cases += [(f"{key} NaN", array(key, lambda a: np.full(a.shape, np.nan, np.float32))),
                  (f"{key} shape", array(key, lambda a: np.zeros(a.shape[:1] + (7,), a.dtype))),
                  (f"{key} dtype", array(key, lambda a: a.astype(np.float64) + 0.5)),
                  (f"{key} missing", array(key, lambda a: None))]
    cases += [(f"truncated {n}", raw(lambda b, n=n: b[:n])) for n in (0, 10, 100, 1000, -50)]
    def flip(i):
        return raw(lambda b: b[:i] + bytes([b[i] ^ 0xFF]) + b[i + 1:])

    with zipfile.ZipFile(src) as zf:
        members = zf.infolist()
    data = src.read_bytes()
    for m in members[::4]:  # the last data byte of a member: its CRC no longer matches
        extra = int.from_bytes(data[m.header_offset + 28:m.header_offset + 30], "little")
        end = m.header_offset + 30 + len(m.filename) + extra + m.compress_size - 1
        cases.append((f"flipped data of {m.filename}", flip(end)))
    cases += [(f"flipped byte {i}", flip(i)) for i in (0, 30, -10, -22, -30)]
    return cases


def test_malformed_checkpoints_are_one_clear_error(files, tmp_path):
    root, batch = files
    start = io.load_checkpoint(root / "checkpoint.npz", LEARNER, batch, RUN)  # valid one loads
    assert start[0] == 3 and start[2].rollouts.shape == (2, 3)
    cases = checkpoint_cases(root)
    for i, (label, write) in enumerate(cases):
        bad = tmp_path / f"c{i}.npz"
        write(bad)
        with pytest.raises(ValueError) as info:
            io.load_checkpoint(bad, LEARNER, batch, RUN)
        assert str(bad) in str(info.value), (label, str(info.value))
    assert len(cases) >= 50


def skill_cases(root):
    src = root / "skill.npz"

    def meta(edit):
        def write(dst):
            def change(name, arr):
                if name != "meta":
                    return arr
                m = json.loads(str(arr))
                edit(m)
                return np.asarray(json.dumps(m))
            rewrite(src, dst, change)
        return write

    def setter(*path_value):
        *path, value = path_value

        def edit(m):
            node = m
            for k in path[:-1]:
                node = node[k]
            if value is KeyError:
                del node[path[-1]]
            else:
                node[path[-1]] = value
        return edit

    cases = [("no num_params", meta(setter("num_params", KeyError))),
             ("num_params str", meta(setter("num_params", "4"))),
             ("extra config", meta(setter("learner_config", "bogus", 1))),
             ("config list", meta(setter("learner_config", [1, 2]))),
             ("pop_size 1e10", meta(setter("search", "pop_size", 1e10))),
             ("pop_size 10**10", meta(setter("search", "pop_size", 10**10))),
             ("n_hidden 10**6", meta(setter("skill", "n_hidden", 10**6))),
             ("unknown skill", meta(setter("skill", "name", "mlp"))),
             ("unknown task", meta(setter("task", "name", "juggling"))),
             ("task config", meta(setter("task", "n_links", -3))),
             ("format", meta(setter("format", "jaxps-skill-v1"))),
             ("meta list", lambda dst: with_header(src, dst, "meta", lambda t: "[1]")),
             ("bad key", lambda dst: rewrite(src, dst, lambda k, a: a[:1] if k == "state_5"
                                            else a)),  # the key's data (after ELMState's 5)
             ("no state_0", lambda dst: rewrite(src, dst, lambda k, a: None if k == "state_0"
                                               else a)),
             ("state_2 shape", lambda dst: rewrite(src, dst, lambda k, a: a.T[:3]
                                                  if k == "state_2" else a)),
             ("plan", meta(setter("plan", [{"name": "nope"}]))),
             ("another plan", meta(setter("plan", [{"name": "nearest"}, {"name": "search"}])))]
    return cases


def test_malformed_skill_files_are_one_clear_error(files, tmp_path):
    root, _ = files
    learner, state, meta = io.load_skill(root / "skill.npz")  # the valid one loads
    assert meta["skill"]["name"] == "elm"
    for i, (label, write) in enumerate(skill_cases(root)):
        bad = tmp_path / f"s{i}.npz"
        write(bad)
        with pytest.raises(ValueError) as info:
            io.load_skill(bad)
        assert str(bad) in str(info.value), (label, str(info.value))


def lock_is_held(path) -> bool:
    if not path.exists():
        return False
    with open(path, "a+b") as f:
        try:
            fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            return True
        fcntl.flock(f, fcntl.LOCK_UN)
        return False


def test_a_second_run_on_the_same_folder_exits_2_and_the_first_completes(tmp_path):
    out = tmp_path / "run"
    cmd = [sys.executable, "-m", "jaxps", "run", "planar-arm", "--quick", "--seeds", "1",
           "--out", str(out), "--quiet"]
    first = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline = time.time() + 120
    while not lock_is_held(out / ".jaxps.lock") and time.time() < deadline:
        time.sleep(0.05)
    second = subprocess.run(cmd, capture_output=True, text=True, timeout=120)
    _, err = first.communicate(timeout=600)
    assert first.returncode == 0, err[-2000:]
    assert second.returncode == 2
    assert second.stderr.strip().count("\n") == 0 and "another jaxps run" in second.stderr
    assert io.read_checkpoint_header(out / "checkpoint.npz")["tasks_done"] == 60
    assert json.loads((out / "summary.json").read_text())["n_train_tasks"] == 60
    assert not [p for p in os.listdir(out) if p.endswith(".tmp")]  # no temporary left
