"""Shared bits of the benchmark scripts: arguments, JSON output, device line."""

from __future__ import annotations

import argparse
import datetime
import json
import sys
from pathlib import Path

import jax


class _Parser(argparse.ArgumentParser):
    """Arguments of a benchmark; ``--markdown`` makes every ``table`` Markdown."""

    def parse_args(self, *args, **kwargs):
        global MARKDOWN
        parsed = super().parse_args(*args, **kwargs)
        MARKDOWN = bool(parsed.markdown)
        return parsed


MARKDOWN = False  # set from --markdown by the parser


def parser(description: str, default_out: str) -> argparse.ArgumentParser:
    p = _Parser(description=description)
    p.add_argument("--quick", action="store_true", help="small setting (CPU, minutes)")
    p.add_argument("--out", default=default_out, help="output JSON path (PNG next to it)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--markdown", action="store_true",
                   help="print the table as Markdown (as in benchmarks/README.md)")
    return p


def provenance(args) -> dict:
    from jaxps.app.report import device_description

    return {
        "device": device_description(),
        "date": datetime.date.today().isoformat(),
        "jax_version": jax.__version__,
        "quick": bool(args.quick),
        "command": " ".join([Path(sys.argv[0]).name, *sys.argv[1:]]),
    }


def write_json(path, payload: dict) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(payload, indent=2))
    return path


def _cell(c) -> str:
    """A float as 3 significant digits, but never in e-notation from 1,000 to 1e9 (a
    total of 10,570 rollouts prints as 10,570, not 1.06e+04)."""
    if isinstance(c, float) and 999.5 <= abs(c) < 1e9:
        return f"{c:,.0f}"
    return f"{c:.3g}" if isinstance(c, float) else str(c)


def table(rows: list[list], header: list[str], markdown: bool | None = None) -> str:
    """The rows as an aligned text table, or (``markdown``; default: the ``--markdown``
    flag) as a Markdown table."""
    cells = [header] + [[_cell(c) for c in r] for r in rows]
    if MARKDOWN if markdown is None else markdown:
        lines = ["| " + " | ".join(r) + " |" for r in cells]
        return "\n".join([lines[0], "|" + "---|" * len(header), *lines[1:]])
    widths = [max(len(r[i]) for r in cells) for i in range(len(header))]
    lines = ["  ".join(c.rjust(w) for c, w in zip(r, widths, strict=True)) for r in cells]
    lines.insert(1, "  ".join("-" * w for w in widths))
    return "\n".join(lines)


def median_interval(values) -> list[float] | None:
    """The 90 % percentile-bootstrap interval of the median over seeds (``ratio_interval``
    of the values over ones); None for one seed."""
    import numpy as np

    from jaxps.app.report import ratio_interval

    values = np.asarray(values, float)
    return list(ratio_interval(values, np.ones_like(values))) if values.size > 1 else None
