"""The README's two commands stay true (CI runs exactly the README's test command), its
code and the guide's run and learn, the README stays a first five minutes' read, and the
notebooks open with what they show."""

import json
import tomllib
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


def readme_code(section: str, doc: str = "README.md") -> str:
    text = (ROOT / doc).read_text().split(f"## {section}\n", 1)[1]
    return text.split("```python", 1)[1].split("```", 1)[0]


def test_readme_is_a_first_five_minutes_read():
    """At most 1,500 words; the words it defines come before the sections that use them;
    what else there is and where."""
    readme = (ROOT / "README.md").read_text()
    assert len(readme.split()) <= 1500
    words = readme.index("## The words")
    for term in ("**τ**", "**θ**", "**rollout**", "**r_th**", "**θ_home**", "**PS**", "**σ₀**",
                 "**Nλ**", "**α**", "**plan**", "**stages**"):
        assert words < readme.index(term) < readme.index("## Two commands"), term
    for where in ("docs/guide.md", "benchmarks/README.md", "docs/build_api.py", "CHANGELOG.md",
                  'pip install -e ".[notebooks]"'):
        assert where in readme, where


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
    assert rollouts[-10:].sum() <= 0.1 * rollouts[:10].sum()  # PS takes over (totals:
    # a median of the first 10 tasks is 1 where PS learns within a few)
    assert float(namespace["history"].eval_success_rate[-1]) >= 0.7


def test_readme_movement_example_runs_and_learns():
    """A DMP of one's own (θ: weights, then the goal's offsets), with the σ₀/α rule."""
    code = readme_code("Your own movement")
    assert len(code.strip().splitlines()) <= 25 and "learn_goal=True" in code
    namespace: dict = {}
    exec(compile(code, "README.md", "exec"), namespace)  # noqa: S102
    rollouts = namespace["history"].rollouts
    assert rollouts.shape == (40,) and namespace["path"].shape == (50, 2)
    # PS takes over: most of the last ten need only the PS check (a search or two may
    # remain, their length a matter of the CMA-ES path)
    assert np.median(np.asarray(rollouts[-10:])) == 1
    assert rollouts[-10:].sum() <= 0.5 * rollouts[:10].sum()
    assert float(namespace["history"].eval_success_rate[-1]) >= 0.7


def test_guide_callback_example_runs_and_learns():
    namespace: dict = {}
    code = readme_code("A simulator of your own", "docs/guide.md")
    exec(compile(code, "docs/guide.md", "exec"), namespace)  # noqa: S102
    rollouts = namespace["history"].rollouts
    assert rollouts.shape == (30,)
    assert rollouts[-10:].sum() <= 0.1 * rollouts[:10].sum()


def test_guide_own_stage_example_runs_in_a_learner():
    """The guide's stage, written outside jaxps/, runs in a learner and counts its own
    rollouts (one where PS failed after a solved task)."""
    namespace: dict = {}
    code = readme_code("A stage of your own", "docs/guide.md")
    exec(compile(code, "docs/guide.md", "exec"), namespace)  # noqa: S102
    assert namespace["learner"].stage_names == ("ps", "previous", "search")
    history = namespace["history"]
    by_stage = np.asarray(history.rollouts_by_stage)
    np.testing.assert_array_equal(history.rollouts, by_stage.sum(axis=1))
    assert set(np.unique(by_stage[:, 1])) == {0, 1}
    np.testing.assert_array_equal(by_stage[:, 2], np.asarray(history.generations) * 10)


def test_notebooks_open_with_what_they_show_and_an_extra_opens_them():
    """Each notebook's first cell is markdown: a title, then what it shows; the extra
    ``notebooks`` installs a Jupyter front end; the README names each notebook."""
    readme = (ROOT / "README.md").read_text()
    for path in sorted((ROOT / "notebooks").glob("*.ipynb")):
        first = json.loads(path.read_text())["cells"][0]
        text = "".join(first["source"])
        assert first["cell_type"] == "markdown" and text.startswith("# "), path.name
        assert "This notebook shows" in text.splitlines()[1], path.name
        assert path.stem in readme, path.name
    extras = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"][
        "optional-dependencies"]
    assert any(dep.startswith(("jupyterlab", "notebook")) for dep in extras["notebooks"])
