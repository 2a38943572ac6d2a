"""Build the API reference of jaxps from its docstrings with pdoc (Google style).

``python docs/build_api.py [OUT]`` writes HTML for every module of the package into OUT
(default ``docs/api``, not tracked) and exits with status 1 if pdoc warned about anything
(an annotation it cannot resolve, a docstring it cannot parse); ``tests/test_api_docs.py``
runs it.
"""

from __future__ import annotations

import importlib
import pkgutil
import sys
import warnings
from pathlib import Path

DEFAULT_OUT = Path(__file__).resolve().parent / "api"


def module_names(package: str = "jaxps") -> list[str]:
    """The package and all its submodules, by dotted name, sorted; not ``__main__`` (the
    ``python -m`` entry point runs the command line when imported)."""
    root = importlib.import_module(package)
    found = [m.name for m in pkgutil.walk_packages(root.__path__, f"{package}.")
             if not m.name.endswith(".__main__")]
    return sorted([package, *found])


def constructors_in_their_modules(names: list[str]) -> None:
    """Give each NamedTuple's generated ``__new__`` the module of its class.

    ``collections.namedtuple`` compiles ``__new__`` in a namespace of its own, where pdoc
    cannot resolve the postponed annotations (``from __future__ import annotations``) of
    the fields; in the class's module it can.
    """
    for name in names:
        for obj in vars(importlib.import_module(name)).values():
            new = getattr(obj, "__new__", None) if isinstance(obj, type) else None
            if hasattr(obj, "_fields") and str(getattr(new, "__module__", "")).startswith(
                    "namedtuple_"):
                new.__module__ = obj.__module__


def build(out=DEFAULT_OUT) -> list[str]:
    """Write the HTML reference into ``out``.

    Returns:
        The warnings pdoc emitted (empty for a clean build).
    """
    import pdoc
    import pdoc.render

    names = module_names()
    constructors_in_their_modules(names)
    pdoc.render.configure(docformat="google")
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        pdoc.pdoc(*covering_specs(names), output_directory=Path(out))
    return [str(w.message) for w in caught]


def covering_specs(names: list[str]) -> list[str]:
    """The fewest of ``names`` (parents first) whose pdoc walk reaches all of them once: a
    package's walk takes its submodules (those of ``__all__`` where it has one)."""
    from pdoc.extract import walk_specs

    specs, covered = [], set()
    for name in names:
        if name not in covered:
            specs.append(name)
            covered.update(walk_specs([name]))
    return specs


def main(argv: list[str]) -> int:
    out = Path(argv[0]) if argv else DEFAULT_OUT
    problems = build(out)
    for message in problems:
        print(f"pdoc: warning: {message}", file=sys.stderr)
    print(f"API reference in {out} ({len(problems)} warnings)")
    return 1 if problems else 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
