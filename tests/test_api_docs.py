"""The API reference builds from the docstrings with pdoc, without a warning."""

import importlib.util
from pathlib import Path

BUILD = Path(__file__).resolve().parents[1] / "docs" / "build_api.py"


def test_api_reference_builds_without_warnings(tmp_path):
    spec = importlib.util.spec_from_file_location("build_api", BUILD)
    build_api = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(build_api)
    assert build_api.build(tmp_path) == []
    for page in ("jaxps.html", "jaxps/dmp.html", "jaxps/app/show.html", "jaxps/app/export.html",
                 "jaxps/tasks/reaching.html", "jaxps/app/cli.html"):
        assert (tmp_path / page).is_file(), page
    assert "policy_dmp" in (tmp_path / "jaxps/tasks/reaching.html").read_text()
    names = build_api.module_names()
    assert "jaxps.app.show" in names and "jaxps.__main__" not in names
    assert build_api.covering_specs(names)[0] == "jaxps"
