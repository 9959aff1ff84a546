"""Figures as text: one experiment's two-column table, and two runs side by side in markdown."""

from __future__ import annotations

import math
from typing import Any

from sitl_plant.link_probe.readouts import Figures


def format_value(v: Any) -> str:
    """A figure as text: lists comma-joined, None as ``–``, booleans as yes/no."""
    if v is None:
        return "–"
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, float) and math.isnan(v):
        return "NaN"
    if isinstance(v, (list, tuple)):
        return ", ".join(format_value(x) for x in v) if v else "none"
    return str(v)


def format_table(vehicle: str, name: str, figures: Figures) -> str:
    """A readable two-column table of one experiment's figures."""
    width = max(len(k) for k in figures)
    lines = [f"== {name} ({vehicle})"]
    lines += [f"  {k:<{width}}  {format_value(v)}" for k, v in figures.items()]
    return "\n".join(lines)


def compare_markdown(a: dict[str, Any], b: dict[str, Any]) -> str:
    """Markdown tables, one per experiment: figure | a's vehicle | b's vehicle."""
    out = []
    names = list(a["experiments"]) + [n for n in b["experiments"] if n not in a["experiments"]]
    for name in names:
        fa, fb = a["experiments"].get(name, {}), b["experiments"].get(name, {})
        keys = list(fa) + [k for k in fb if k not in fa]
        out += [f"### {name}", "", f"| figure | {a['vehicle']} | {b['vehicle']} |", "|---|---|---|"]
        out += [f"| {_cell(k)} | {_cell(fa.get(k))} | {_cell(fb.get(k))} |" for k in keys]
        out.append("")
    return "\n".join(out)


def _cell(v: Any) -> str:
    return format_value(v).replace("|", "\\|")
