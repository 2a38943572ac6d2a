"""The README's two commands stay true: CI runs exactly the README's test command."""

from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]


def test_ci_runs_the_readme_test_command():
    readme = (ROOT / "README.md").read_text()
    ci = (ROOT / ".ci" / "run").read_text().strip().splitlines()[-1]
    assert ci in readme
    assert "pytest" in ci and '.[dev]' in ci


def test_readme_main_job_command_names_a_registered_experiment():
    from jaxps.app.presets import EXPERIMENTS

    readme = (ROOT / "README.md").read_text()
    line = next(ln for ln in readme.splitlines() if "jaxps run" in ln and "pip install" in ln)
    name = line.split("jaxps run", 1)[1].split()[0]
    assert name in EXPERIMENTS


def readme_code(section: str) -> str:
    text = (ROOT / "README.md").read_text().split(f"## {section}", 1)[1]
    return text.split("```python", 1)[1].split("```", 1)[0]


def test_readme_library_example_runs():
    namespace: dict = {}
    code = readme_code("The library in 10 lines")
    assert len(code.strip().splitlines()) <= 10
    exec(compile(code, "README.md", "exec"), namespace)  # noqa: S102
    assert namespace["history"].rollouts.shape == (3, 60)
    assert namespace["theta"].shape == (10,)


def test_readme_own_task_example_runs_and_learns():
    code = readme_code("Your own task")
    assert len(code.strip().splitlines()) <= 25
    namespace: dict = {}
    exec(compile(code, "README.md", "exec"), namespace)  # noqa: S102
    rollouts = namespace["history"].rollouts
    assert rollouts.shape == (40,)
    assert np.median(rollouts[-10:]) <= 0.1 * np.median(rollouts[:10])  # PS takes over
    assert float(namespace["history"].eval_success_rate[-1]) >= 0.7


def test_readme_callback_example_runs_and_learns():
    namespace: dict = {}
    exec(compile(readme_code("A simulator of your own"), "README.md", "exec"), namespace)  # noqa: S102
    rollouts = namespace["history"].rollouts
    assert rollouts.shape == (30,)
    assert np.median(rollouts[-10:]) <= 0.1 * np.median(rollouts[:10])


def test_readme_own_stage_example_runs_in_a_learner():
    """The README's stage, written outside jaxps/, runs in a learner and counts its own
    rollouts (one where PS failed after a solved task)."""
    namespace: dict = {}
    exec(compile(readme_code("Your own stage"), "README.md", "exec"), namespace)  # noqa: S102
    assert namespace["learner"].stage_names == ("ps", "previous", "search")
    history = namespace["history"]
    by_stage = np.asarray(history.rollouts_by_stage)
    np.testing.assert_array_equal(history.rollouts, by_stage.sum(axis=1))
    assert set(np.unique(by_stage[:, 1])) == {0, 1}
    np.testing.assert_array_equal(by_stage[:, 2], np.asarray(history.generations) * 10)
