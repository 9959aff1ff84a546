"""`companion campaign report TABLE`: markdown of a campaign's statistics, and box plots.

:func:`render_report` is pure (rows in, markdown out): per figure, a table of every cell
(controller × case × wind level × airframe: n, mean, median, std, IQR, 95 % BCa interval of
the mean over seeds) and the paired comparisons of every controller with the baseline on the
same seeds (ratio of means with its interval); companion.evaluation.statistics says what they
are. A lockstep flight whose plant timed out waiting for a step (``lockstep_timeouts`` > 0: it
ran free for a while, so it is not the flight its seed names) is listed, counted beside its
cell's n and left out of every statistic and plot. :func:`distribution_figure` draws one figure's distributions per cell (box and every seed
as a point) with matplotlib's object API, as companion.evaluation.plot does.
"""

from __future__ import annotations

import argparse
import math
import sys
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np
from matplotlib.figure import Figure

from companion.evaluation.campaign_inputs import split_list
from companion.evaluation.campaign_table import (FIGURE_COLUMNS, TableError, lockstep_timed_out,
                                                 read_table, timing_degraded)
from companion.evaluation.statistics import (CONFIDENCE, RESAMPLES, cell_samples, cell_summaries,
                                             paired_comparisons)

__all__ = ["DEFAULT_METRICS", "display_unit", "render_report", "distribution_figure",
           "write_report", "main"]

DEFAULT_METRICS = ("hold_rms_3d_m", "rms_3d_m", "max_3d_m", "ss_error_3d_m", "max_tilt_deg")
"""Figures reported unless ``--metric`` says otherwise (docs/evaluation.md defines them)."""


def display_unit(metric: str) -> tuple[str, float]:
    """(unit, scale) a figure is shown in: metres as cm, the rest in their own unit."""
    if metric.endswith("_m") or "_m." in metric:
        return "cm", 100.0
    for suffix, unit in (("_s", "s"), ("_deg", "°"), ("_ms", "ms"), ("_n", "N"), ("_pct", "%"),
                         ("_hz", "Hz")):
        if metric.endswith(suffix) or f"{suffix}." in metric:
            return unit, 1.0
    return "", 1.0


def _f(v: float, scale: float = 1.0, digits: int = 3) -> str:
    if v is None or not math.isfinite(v):
        return "—"
    x = v * scale
    if x != 0 and abs(x) < 1e-3:
        return f"{x:.2e}"
    text = f"{x:#.{digits}g}"            # keeps trailing zeros: 1.30, not 1.3
    return text[:-1] if text.endswith(".") else text


def _level_key(text: str) -> float:
    try:
        return float(text)
    except ValueError:
        return math.inf


def _order(rows: Sequence[Mapping[str, str]], key: str) -> list[str]:
    seen = list(dict.fromkeys(r.get(key, "") for r in rows))
    return sorted(seen, key=_level_key) if key == "wind_level" else seen


def _table(head: Sequence[str], body: Sequence[Sequence[str]]) -> list[str]:
    return ["| " + " | ".join(head) + " |", "|" + "---|" * len(head),
            *("| " + " | ".join(r) + " |" for r in body)]


def render_report(rows: Sequence[Mapping[str, str]], *,
                  metrics: Sequence[str] = DEFAULT_METRICS, baseline: str | None = None,
                  confidence: float = CONFIDENCE, resamples: int = RESAMPLES, seed: int = 0,
                  method: str = "bca", table_name: str = "flights.csv",
                  figures: Mapping[str, str] | None = None) -> str:
    """The campaign report of a table's ``rows`` (markdown). ``baseline``: the controller the
    others are compared with (default: ``pid`` if flown, else the first controller)."""
    controllers = _order(rows, "controller")
    baseline = baseline or ("pid" if "pid" in controllers else (controllers or [""])[0])
    ok = [r for r in rows if r.get("status") == "ok"]
    failed = [r for r in rows if r.get("status") != "ok"]
    timed_out = [r for r in ok if lockstep_timed_out(r)]
    degraded = [r for r in ok if timing_degraded(r)]
    measured = [r for r in rows if not lockstep_timed_out(r)]   # what the statistics see
    seeds = sorted({int(float(r["seed"])) for r in rows if r.get("seed")})
    failed_in = _per_cell(failed)
    timed_out_in = _per_cell(timed_out)
    pct = f"{100 * confidence:g} %"
    marks = "".join(text for n, text in (
        (len(timed_out), f", {len(timed_out)} with lockstep timeouts (left out of the "
                         f"statistics)"),
        (len(degraded), f", {len(degraded)} with degraded timing")) if n)
    lines = [
        "# Campaign report", "",
        f"Table `{table_name}`: {len(rows)} flights, {len(ok)} landed and measured, "
        f"{len(failed)} failed{marks}.",
        "",
        f"- controllers: {', '.join(controllers)}",
        f"- cases: {', '.join(_order(rows, 'case'))}",
        f"- wind levels: {', '.join(_order(rows, 'wind_level'))}",
        f"- airframes: {', '.join(_order(rows, 'airframe'))}",
        f"- seeds: {len(seeds)} ({_seed_text(seeds)})",
        "",
        f"Per cell, over its seeds (flights that landed and were measured; a figure that is "
        f"undefined for a flight, such as a rise time on a hover, is left out of its n): mean, "
        f"median, sample std, IQR (q3 − q1) and the {pct} **BCa bootstrap** interval of the "
        f"mean ({resamples} resamples of the seeds, seeded: rerunning the report gives the same "
        f"intervals)."
        + (f" Paired: each controller against **{baseline}** on the seeds both flew (the same "
           f"wind realisation), the **ratio of means** (< 1: lower than {baseline}) with its "
           f"{pct} BCa interval from resampling seeds in pairs, and the seeds on which it was "
           f"lower. An interval that excludes 1 is a difference the seeds support."
           if len(controllers) > 1 else "")
        + " With few seeds (n < 10) the intervals are rough: the bootstrap under-covers.",
    ]
    if failed:
        lines += ["", "## Failed flights", ""]
        lines += _table(("run", "outcome", "logs"), [
            (r.get("run_id", ""), r.get("outcome", "").replace("|", "/"),
             ", ".join(x for x in (r.get("flight_log"), r.get("truth_log"), r.get("error_log"))
                       if x) or "—") for r in failed])
    if timed_out:
        lines += ["", "## Lockstep timeouts", "",
                  "Flights whose plant waited longer than its lockstep timeout for a step and "
                  "ran free for a while: not the flight their seed names, so they are left out "
                  "of every statistic below (counted beside n).", ""]
        lines += _table(("run", "lockstep timeouts", "logs"), [
            (r.get("run_id", ""), r.get("lockstep_timeouts", ""),
             ", ".join(x for x in (r.get("flight_log"), r.get("truth_log")) if x) or "—")
            for r in timed_out])
    for metric in metrics:
        unit, scale = display_unit(metric)
        u = f" [{unit}]" if unit else ""
        summaries = cell_summaries(measured, metric, confidence=confidence, resamples=resamples,
                                   seed=seed, method=method)
        lines += ["", f"## {metric}{u}", ""]
        if not summaries:
            lines.append("No flight has this figure.")
            continue
        body = []
        for cell in _cells_in_order(rows, summaries):
            s = summaries[cell]
            extra = ", ".join(f"+{k} {what}" for k, what in (
                (failed_in.get(cell, 0), "failed"), (timed_out_in.get(cell, 0), "timed out"))
                if k)
            body.append((*cell, f"{s.n} ({extra})" if extra else str(s.n),
                         _f(s.mean, scale), _f(s.median, scale),
                         _f(s.std, scale), _f(s.iqr, scale),
                         f"{_f(s.ci_low, scale)} – {_f(s.ci_high, scale)}"))
        lines += _table(("case", "wind level", "airframe", "controller", "n", "mean", "median",
                         "std", "IQR", f"{pct} CI of the mean"), body)
        comps = paired_comparisons(measured, metric, baseline, confidence=confidence,
                                   resamples=resamples, seed=seed, method=method)
        if comps:
            lines += ["", f"Paired with {baseline} (ratio of means, {metric}):", ""]
            lines += _table(("case", "wind level", "airframe", "controller", "seeds",
                             f"mean ÷ {baseline} mean", f"{pct} CI", "seeds lower"), [
                (c.case, c.wind_level, c.airframe, c.controller, str(c.result.n),
                 _f(c.result.ratio), f"{_f(c.result.ci_low)} – {_f(c.result.ci_high)}",
                 f"{c.result.a_lower}/{c.result.n}") for c in comps])
        if figures and metric in figures:
            lines += ["", f"![{metric}]({figures[metric]})"]
    return "\n".join(lines) + "\n"


def _per_cell(rows: Sequence[Mapping[str, str]]) -> dict[tuple[str, ...], int]:
    out: dict[tuple[str, ...], int] = {}
    for r in rows:
        cell = tuple(str(r.get(k, "")) for k in ("case", "wind_level", "airframe", "controller"))
        out[cell] = out.get(cell, 0) + 1
    return out


def _seed_text(seeds: Sequence[int]) -> str:
    if not seeds:
        return "none"
    if seeds == list(range(seeds[0], seeds[-1] + 1)):
        return f"{seeds[0]}–{seeds[-1]}" if len(seeds) > 1 else str(seeds[0])
    return ", ".join(map(str, seeds[:10])) + (" …" if len(seeds) > 10 else "")


def _cells_in_order(rows, cells) -> list[tuple[str, ...]]:
    rank = {k: {v: i for i, v in enumerate(_order(rows, k))}
            for k in ("case", "wind_level", "airframe", "controller")}
    return sorted(cells, key=lambda c: (rank["case"][c[0]], rank["wind_level"][c[1]],
                                        rank["airframe"][c[2]], rank["controller"][c[3]]))


def distribution_figure(rows: Sequence[Mapping[str, str]], metric: str) -> Figure | None:
    """Box plot per cell with every seed drawn as a point (jittered), one panel per case, groups
    of wind level × airframe along x, one colour per controller (lockstep flights that timed
    out left out). None without data."""
    samples = cell_samples([r for r in rows if not lockstep_timed_out(r)], metric)
    if not samples:
        return None
    unit, scale = display_unit(metric)
    cases = [c for c in _order(rows, "case") if any(k[0] == c for k in samples)]
    controllers = [c for c in _order(rows, "controller") if any(k[3] == c for k in samples)]
    groups = [(lv, af) for lv in _order(rows, "wind_level") for af in _order(rows, "airframe")
              if any(k[1] == lv and k[2] == af for k in samples)]
    width = max(6.0, 1.0 + 0.45 * len(groups) * len(controllers))
    fig = Figure(figsize=(min(width, 30.0), 2.8 * len(cases) + 0.8), layout="constrained")
    axes = np.atleast_1d(fig.subplots(len(cases), 1, squeeze=False)[:, 0])
    jitter = np.random.default_rng(0)
    step = 1.0 / (len(controllers) + 1)
    for ax, case in zip(axes, cases):
        values_all = []
        for gi, (level, airframe) in enumerate(groups):
            for ci, ctl in enumerate(controllers):
                values = samples.get((case, level, airframe, ctl))
                if not values:
                    continue
                y = np.array(list(values.values())) * scale
                values_all.append(y)
                x = gi + (ci + 1) * step - 0.5
                ax.boxplot([y], positions=[x], widths=step * 0.8, showfliers=False,
                           patch_artist=True, manage_ticks=False,
                           boxprops=dict(facecolor=f"C{ci}", alpha=0.35, lw=0.8),
                           medianprops=dict(color=f"C{ci}", lw=1.4),
                           whiskerprops=dict(lw=0.8), capprops=dict(lw=0.8))
                ax.plot(x + jitter.uniform(-0.25, 0.25, y.size) * step, y, "o", ms=2.5,
                        color=f"C{ci}", alpha=0.8)
        ax.set_xticks(range(len(groups)))
        ax.set_xticklabels([f"wind ×{lv}\n{af}" for lv, af in groups], fontsize=8)
        ax.set_xlim(-0.6, len(groups) - 0.4)
        ax.set_title(case, fontsize=10)
        ax.set_ylabel(f"{metric}{f' [{unit}]' if unit else ''}", fontsize=8)
        ax.grid(True, axis="y", lw=0.4, alpha=0.5)
        data = np.concatenate(values_all) if values_all else np.zeros(0)
        if data.size and np.all(data > 0) and data.max() / data.min() > 100.0:
            ax.set_yscale("log")
    handles = [axes[0].plot([], [], "s", color=f"C{i}", alpha=0.6, label=c)[0]
               for i, c in enumerate(controllers)]
    axes[0].legend(handles=handles, loc="best", fontsize=8, ncol=min(len(controllers), 6))
    fig.suptitle(f"{metric} per cell, one point per seed (box: quartiles, whiskers 1.5 IQR)",
                 fontsize=10)
    return fig


def write_report(rows: Sequence[Mapping[str, str]], out_dir: str | Path, *,
                 metrics: Sequence[str] = DEFAULT_METRICS, baseline: str | None = None,
                 confidence: float = CONFIDENCE, resamples: int = RESAMPLES, seed: int = 0,
                 method: str = "bca", table_name: str = "flights.csv") -> list[Path]:
    """Write ``report.md`` and ``figures/<metric>.png`` into ``out_dir``; returns the paths."""
    from companion.evaluation.plot import save_figure

    out = Path(out_dir)
    written: list[Path] = []
    figures: dict[str, str] = {}
    for metric in metrics:
        fig = distribution_figure(rows, metric)
        if fig is not None:
            written.append(save_figure(fig, out / "figures" / f"{metric}.png"))
            figures[metric] = f"figures/{metric}.png"
    md = out / "report.md"
    md.parent.mkdir(parents=True, exist_ok=True)
    md.write_text(render_report(rows, metrics=metrics, baseline=baseline, confidence=confidence,
                                resamples=resamples, seed=seed, method=method,
                                table_name=table_name, figures=figures))
    return [md, *written]


# --- the command ---------------------------------------------------------------------------------


def main(argv: Sequence[str]) -> int:
    """``companion campaign report TABLE [--out DIR] [--metric M] [--baseline CTL] ...``."""
    p = argparse.ArgumentParser(prog="companion campaign report",
                                description="Statistics over seeds of a campaign table: "
                                            "report.md (per-cell tables, paired comparisons) "
                                            "and figures/<metric>.png (box plots).")
    p.add_argument("table", type=Path, metavar="TABLE", help="a campaign's flights.csv")
    p.add_argument("--out", type=Path, metavar="DIR", help="default: the table's folder")
    p.add_argument("--metric", action="append", metavar="LIST",
                   help=f"figures to report: any figure column of the table, or wall_s, cpu_s, "
                        f"sim_s (default {','.join(DEFAULT_METRICS)})")
    p.add_argument("--baseline", metavar="CTL",
                   help="controller the others are compared with (default pid if flown, else "
                        "the first)")
    p.add_argument("--confidence", type=float, default=0.95, help="default 0.95")
    p.add_argument("--resamples", type=int, default=10_000, help="bootstrap resamples")
    p.add_argument("--bootstrap-seed", type=int, default=0, help="seed of the resampling")
    p.add_argument("--method", choices=("bca", "percentile"), default="bca")
    args = p.parse_args(list(argv))
    try:
        rows = read_table(args.table)
    except TableError as e:
        return _refuse(str(e))
    metrics = split_list(args.metric) or list(DEFAULT_METRICS)
    for m in metrics:
        if m not in FIGURE_COLUMNS + ("wall_s", "cpu_s", "sim_s", "attempts"):
            return _refuse(f"--metric {m!r}: not a figure of the table (e.g. "
                           f"{', '.join(DEFAULT_METRICS)})")
    controllers = {r.get("controller") for r in rows}
    if args.baseline and args.baseline not in controllers:
        return _refuse(f"--baseline {args.baseline!r}: not flown in this table "
                       f"({', '.join(sorted(c for c in controllers if c))})")
    if not 0 < args.confidence < 1 or args.resamples < 100:
        return _refuse("--confidence must be in (0, 1) and --resamples >= 100")
    for path in write_report(rows, args.out or args.table.parent, metrics=metrics,
                             baseline=args.baseline, confidence=args.confidence,
                             resamples=args.resamples, seed=args.bootstrap_seed,
                             method=args.method, table_name=args.table.name):
        print(f"wrote {path}")
    return 0


def _refuse(text: str) -> int:
    print(f"companion campaign report: {text}", file=sys.stderr)
    return 2
