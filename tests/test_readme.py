"""The README's two commands stay true: CI runs exactly the README's test command."""

from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def test_ci_runs_the_readme_test_command():
    readme = (ROOT / "README.md").read_text()
    ci = (ROOT / ".ci" / "run").read_text().strip().splitlines()[-1]
    assert ci in readme
    assert "pytest" in ci and '.[dev]' in ci


def test_readme_main_job_command_names_a_registered_experiment():
    from jaxps.experiments import EXPERIMENTS

    readme = (ROOT / "README.md").read_text()
    line = next(ln for ln in readme.splitlines() if "jaxps run" in ln and "pip install" in ln)
    name = line.split("jaxps run", 1)[1].split()[0]
    assert name in EXPERIMENTS


def test_readme_library_example_runs():
    readme = (ROOT / "README.md").read_text()
    section = readme.split("## As a library", 1)[1]
    code = section.split("```python", 1)[1].split("```", 1)[0]
    namespace: dict = {}
    exec(compile(code, "README.md", "exec"), namespace)  # noqa: S102
    assert namespace["history"].rollouts.shape == (3, 60)
    assert namespace["theta"].shape == (10,)
