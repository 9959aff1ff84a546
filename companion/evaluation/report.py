"""The evaluation's report: aggregates, claims, `results.md`, `results.json` and the figures.

Pure apart from writing the files: everything is computed from an :class:`EvaluationRun` (the
flights' :class:`companion.evaluation.evaluate.FlightResult` records), so a report can be regenerated, and
tested, without flying.

Definitions used in the tables (docs/evaluation.md explains them):
- figures are measured on the plant's ground truth; "hold RMS" is the RMS position error over the
  mission rows at least 3 s after their waypoint became the target (disturbance rejection, not
  the step transient), "hold max" the largest error over the same rows;
- with several seeds a cell shows ``mean ± std`` over seeds (``n`` seeds); ratios are ratios of
  medians over seeds;
- a wind is *rejected* when the flight landed without failsafe and its steady-state error (mean
  error over the last second of the final hold) is under 10 cm, the paper's overshoot tolerance;
- a controller *keeps an offset* when its steady-state error is 1 cm or more.
"""

from __future__ import annotations

import json
import math
import subprocess
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from companion.evaluation.cases import CASES, PREVIEW, FlightResult, expected_plain_offset_m

__all__ = [
    "EvaluationRun",
    "Stat",
    "stat",
    "aggregate",
    "CHECK_TOLERANCE",
    "offset_claim",
    "dryden_ratios",
    "paper_verdicts",
    "check_deltas",
    "render_markdown",
    "results_json",
    "write_outputs",
]

OFFSET_FREE_SS_GOAL_M = 0.01
"""Offset-free MPC's goal: steady-state error under this, m (1 cm)."""
OFFSET_KEPT_M = 0.005
"""A controller 'keeps an offset' at or above this steady-state error, m (5 mm: above the
run-to-run tolerance of the figure; the paper's 0.1 N gives plain MPC only about 8 mm)."""
REJECTED_SS_M = 0.10
"""A wind is 'rejected' when the steady-state error is below this, m (the paper's 10 cm)."""
DRYDEN_RATIO_GOAL = 0.5
"""Offset-free MPC's goal in Dryden turbulence: RMS at most this fraction of pid's."""
PAPER_RISE_S = 1.0
PAPER_OVERSHOOT_M = 0.10

CHECK_TOLERANCE: dict[str, float] = {
    "rise_time_s.n": 0.05, "rise_time_s.e": 0.05, "rise_time_s.d": 0.05,
    "overshoot_m.n": 0.01, "overshoot_m.e": 0.01, "overshoot_m.d": 0.01,
    "ss_error_3d_m": 0.005,
    "rms_3d_m": 0.005,
    "hold_rms_3d_m": 0.005,
    "max_3d_m": 0.02,
    "max_tilt_deg": 2.0,
}
"""Largest difference accepted between two flights of the same seed (repeat, or speed factor 1
vs the evaluation's speed factor), per figure, in the figure's unit. The flights differ only by
timing noise: which telemetry sample each control step sees and when each setpoint lands in the
plant's physics steps."""


@dataclass
class EvaluationRun:
    """Everything a report is made from."""

    command: str
    speed_factor: float
    jobs: int
    seeds: list[int]
    cases: list[str]
    controllers: list[str]
    wall_s: float
    results: list["FlightResult"]
    commit: str = field(default="")
    load_average: tuple[float, float] = (float("nan"), float("nan"))
    """The machine's 1-minute load average when the run started and when it ended."""
    lockstep: bool = False
    """Every flight in lockstep (the plant waits for the companion's steps)."""


@dataclass(frozen=True)
class Stat:
    """A figure over seeds."""

    n: int
    median: float
    mean: float
    std: float
    min: float
    max: float

    def to_json(self) -> dict:
        return {k: _json_float(getattr(self, k)) for k in
                ("n", "median", "mean", "std", "min", "max")}


def stat(values: Sequence[float]) -> Stat:
    """Median, mean, std (population), min and max of the finite values."""
    v = np.asarray([x for x in values if x is not None and math.isfinite(x)], float)
    if v.size == 0:
        nan = float("nan")
        return Stat(0, nan, nan, nan, nan, nan)
    return Stat(int(v.size), float(np.median(v)), float(np.mean(v)), float(np.std(v)),
                float(np.min(v)), float(np.max(v)))


def _main_results(run: EvaluationRun) -> list["FlightResult"]:
    return [r for r in run.results if r.spec.purpose == "main"]


def aggregate(run: EvaluationRun) -> dict[str, dict[str, dict[str, Stat]]]:
    """case → controller → figure → :class:`Stat` over the seeds of the main flights."""
    groups: dict[tuple[str, str], list["FlightResult"]] = {}
    for r in _main_results(run):
        if r.ok:
            groups.setdefault((r.spec.case, r.spec.controller), []).append(r)
    out: dict[str, dict[str, dict[str, Stat]]] = {}
    for (case, ctl), rs in groups.items():
        keys = sorted({k for r in rs for k in r.metrics})
        out.setdefault(case, {})[ctl] = {k: stat([r.metrics.get(k, math.nan) for r in rs])
                                         for k in keys}
    return out


def _get(agg, case: str, ctl: str, key: str) -> Stat | None:
    return agg.get(case, {}).get(ctl, {}).get(key)


def _median(agg, case: str, ctl: str, key: str) -> float:
    s = _get(agg, case, ctl, key)
    return s.median if s is not None else float("nan")


# --------------------------------------------------------------------------------------------
# Claims


def offset_claim(agg, cases: Sequence[str] = ("paper-constant", "breeze-hover")) -> dict:
    """Offset-free MPC < 1 cm steady-state error where mpc and lqr keep an offset (≥ 1 cm)."""
    rows = []
    for case in cases:
        if case not in agg:
            continue
        ss = {ctl: _median(agg, case, ctl, "ss_error_3d_m") for ctl in agg[case]}
        of = ss.get("mpc-offset-free", float("nan"))
        of_met = of < OFFSET_FREE_SS_GOAL_M
        kept = {ctl: ss[ctl] >= OFFSET_KEPT_M for ctl in ("mpc", "lqr") if ctl in ss}
        force = [_median(agg, case, next(iter(agg[case])), f"wind_force_mean_n.{a}")
                 for a in "ned"]
        expected = float("nan")
        if all(math.isfinite(f) for f in force) and any(f != 0.0 for f in force):
            expected = expected_plain_offset_m(CASES[case].profile, force)
        rows.append({"case": case, "ss_error_3d_m": ss,
                     "expected_plain_offset_m": expected,
                     "offset_free_below_1cm": bool(of_met),
                     "others_keep_offset": kept,
                     "met": bool(of_met and kept and all(kept.values()))})
    return {"goal": "offset-free MPC steady-state error < 1 cm where mpc and lqr keep an offset "
                    f"(≥ {100 * OFFSET_KEPT_M:g} cm)",
            "rows": rows, "met": bool(rows) and all(r["met"] for r in rows)}


def dryden_ratios(agg) -> dict:
    """RMS of each controller / RMS of pid in the Dryden cases (hold RMS on hovers)."""
    rows = []
    for case, by_ctl in agg.items():
        if not case.startswith("dryden") or "pid" not in by_ctl:
            continue
        key = "hold_rms_3d_m" if case.endswith("hover") else "rms_3d_m"
        pid = _median(agg, case, "pid", key)
        ratios = {ctl: _median(agg, case, ctl, key) / pid for ctl in by_ctl}
        of = ratios.get("mpc-offset-free", float("nan"))
        rows.append({"case": case, "figure": key, "rms_m": {c: _median(agg, case, c, key)
                                                            for c in by_ctl},
                     "ratio_to_pid": ratios, "offset_free_met": bool(of <= DRYDEN_RATIO_GOAL)})
    return {"goal": f"offset-free MPC RMS <= {DRYDEN_RATIO_GOAL:g} x pid RMS",
            "rows": rows, "met": bool(rows) and all(r["offset_free_met"] for r in rows)}


def paper_verdicts(agg, case: str, controller: str = "mpc") -> dict:
    """The paper's reported figures against one case's measurements (paper controller)."""
    if controller not in agg.get(case, {}):
        return {}
    med = lambda k: _median(agg, case, controller, k)  # noqa: E731
    rise = [med(f"rise_time_s.{a}") for a in "ned"]
    over = [med(f"overshoot_m.{a}") for a in "ned"]
    ss = med("ss_error_3d_m")
    failsafe = med("failsafe")
    return {
        "rise_time_s": rise, "rise_met": all(r < PAPER_RISE_S for r in rise),
        "overshoot_m": over, "overshoot_met": all(o <= PAPER_OVERSHOOT_M for o in over),
        "ss_error_3d_m": ss, "rejected": bool(ss < REJECTED_SS_M and failsafe == 0.0),
        "final_tilt_deg": med("final_tilt_deg"), "max_tilt_deg": med("max_tilt_deg"),
        "hold_rms_3d_m": med("hold_rms_3d_m"),
    }


def check_deltas(run: EvaluationRun) -> list[dict]:
    """|difference| of each checked figure between a check flight and its main flight."""
    main = {(r.spec.case, r.spec.controller, r.spec.seed): r for r in _main_results(run) if r.ok}
    rows = []
    for r in run.results:
        if r.spec.purpose == "main" or not r.ok:
            continue
        ref = main.get((r.spec.case, r.spec.controller, r.spec.seed))
        if ref is None:
            continue
        deltas = {k: abs(r.metrics.get(k, math.nan) - ref.metrics.get(k, math.nan))
                  for k in CHECK_TOLERANCE}
        within = {k: bool(d <= CHECK_TOLERANCE[k]) if math.isfinite(d) else
                  (math.isnan(r.metrics.get(k, math.nan)) and math.isnan(ref.metrics.get(k, math.nan)))
                  for k, d in deltas.items()}
        rows.append({"check": r.spec.purpose, "case": r.spec.case,
                     "controller": r.spec.controller, "seed": r.spec.seed,
                     "speed_factor": r.spec.speed_factor,
                     "reference_speed_factor": ref.spec.speed_factor,
                     "delta": deltas, "within_tolerance": within,
                     "all_within": all(within.values())})
    return rows


# --------------------------------------------------------------------------------------------
# Markdown


def _cm(v: float, digits: int = 1) -> str:
    return "—" if v is None or not math.isfinite(v) else f"{100 * v:.{digits}f}"


def _num(v: float, digits: int = 2) -> str:
    return "—" if v is None or not math.isfinite(v) else f"{v:.{digits}f}"


def _cell(s: Stat | None, scale: float = 1.0, digits: int = 2) -> str:
    if s is None or s.n == 0:
        return "—"
    if s.n == 1:
        return f"{scale * s.median:.{digits}f}"
    return f"{scale * s.mean:.{digits}f} ± {scale * s.std:.{digits}f}"


def _yes(flag: bool) -> str:
    return "**met**" if flag else "**not met**"


def _claim_section(title: str, claim: dict, missing: str, head: Sequence[str],
                   rows: Sequence[Sequence[str]], explanation: Callable[[], str],
                   how: str) -> list[str]:
    """A claim's section: heading, goal and verdict, how it was measured, its table and what
    it means (or why it was not evaluated)."""
    if not claim["rows"]:
        return [f"## {title}", "", missing, ""]
    return ([f"## {title}", "", f"Goal: {claim['goal']}. Result: {_yes(claim['met'])}.", "",
             f"Measured: {how}", ""] + _table(head, rows) + [explanation(), ""])


HOW_MEASURED = {
    "rise": "plant ground truth per axis; 10 % → 90 % from the true crossings, the window "
            "reaching back into the hold before the step (`metrics.rise_crossings_s`)",
    "lead": "step time − the true 10 % crossing (> 0: moved before the step)",
    "overshoot": "largest excursion past the target, from the step (or its 10 % crossing) to "
                 "the onset of a gust",
    "gust": "onset = the truth's wind force leaving zero; peak 3-D error after it; recovery = "
            "until the 3-D error stays within 5 cm",
    "settling": "from the step until the error stays in the band to the end of the hold",
    "rejected": "mean 3-D error over the last 1 s of the hold < 10 cm, and no failsafe in "
                "the truth log",
    "offset": "mean 3-D error over the last 1 s of the hold (truth)",
    "inputs": "the controller's own roll/pitch (flight log): peak over the mission, mean over "
              "its last 1 s",
    "dc": "the controller's Δc (flight log), mean over the mission's last 1 s",
    "tilt": "true tilt arccos(cos φ cos θ) (truth): peak over the mission, mean over its last 1 s",
    "hold": "RMS of the 3-D error over the rows ≥ 3 s after their waypoint became the target",
    "attitude": "true attitude against the setpoint the plant tracks (truth): lag by "
                "cross-correlation, RMS error",
}
"""One line per claim of the paper table: how it was measured (the report's last column)."""


def _table(head: Sequence[str], rows: Sequence[Sequence[str]]) -> list[str]:
    out = ["| " + " | ".join(head) + " |", "|" + "|".join("---" for _ in head) + "|"]
    out += ["| " + " | ".join(str(c) for c in row) + " |" for row in rows]
    return out + [""]


def _seeds_text(run: EvaluationRun) -> str:
    s = run.seeds
    return f"seed {s[0]}" if len(s) == 1 else f"seeds {s[0]}–{s[-1]} ({len(s)})"


def _pace_text(run: EvaluationRun) -> str:
    if not run.lockstep:
        return f"plant speed factor {run.speed_factor:g}"
    cap = "as fast as the CPU allows" if run.speed_factor == 0 else \
        f"at most {run.speed_factor:g}x real time"
    return f"in lockstep ({cap}: the plant waits for each control step)"


def _case_command(run: EvaluationRun, case: str, controllers: Sequence[str]) -> str:
    seeds = f" --seed {run.seeds[0]}" + (f" --seeds {len(run.seeds)}" if len(run.seeds) > 1
                                         else "")
    mode = "" if run.lockstep else " --no-lockstep"
    return (f"`companion evaluate --case {case} --controller {','.join(controllers)}{seeds}"
            f"{mode} --speed-factor {run.speed_factor:g}`")


def render_markdown(run: EvaluationRun, figures: Sequence[str] = ()) -> str:
    """The whole results.md."""
    agg = aggregate(run)
    main = _main_results(run)
    failed = [r for r in run.results if not r.ok or r.outcome != "landed"]
    lines = [
        "# Evaluation results",
        "",
        "Generated by `companion evaluate` — do not edit by hand; rerun the command instead.",
        "",
        f"- Command: `{run.command}`" + (f" (commit {run.commit})" if run.commit else ""),
        f"- {len(run.results)} flights ({len(main)} in the tables, the rest are checks), "
        f"{run.jobs} in parallel, {_pace_text(run)}, {_seeds_text(run)}; "
        f"{run.wall_s:.0f} s wall; 1-minute load average {run.load_average[0]:.1f} at the "
        f"start, {run.load_average[1]:.1f} at the end (2 cores).",
        "- Every flight: bundled plant server ⇄ MAVLink (UDP 127.0.0.1) ⇄ MAVSDK ⇄ "
        "`companion.flight.runner.fly`, control loop on the vehicle clock. Figures are measured on the "
        "**plant's ground-truth log**.",
        "- Rows name the command that reproduces them (same seed → same figures within the "
        "tolerances of the last section).",
        "",
    ]
    if failed:
        lines += ["**Flights that did not end landed:**", ""]
        lines += [f"- `{r.spec.run_id}`: {r.outcome}" for r in failed]
        lines.append("")
    degraded = [r for r in run.results if r.metrics.get("timing_degraded")]
    if degraded:
        lines += ["**Flights with degraded timing** (a control period over 4× the median, or "
                  "over 5 % of them beyond 1.5×: the machine starved the loop; their figures are "
                  "less faithful — rerun on a quieter machine or at a lower `--speed-factor`):", ""]
        lines += [f"- `{r.spec.run_id}`: longest control period "
                  f"{r.metrics['loop_period_ms_max']:.0f} ms (median "
                  f"{r.metrics['loop_period_ms_p50']:.0f} ms), "
                  f"{100 * r.metrics.get('loop_late_share', float('nan')):.0f} % of the periods "
                  f"over 1.5× the median" for r in degraded]
        lines.append("")
    retried = [r for r in run.results if r.summary.get("retried")]
    if retried:
        lines += ["**Flights flown again after a failed attempt** (same seed; the table uses the "
                  "last attempt):", ""]
        lines += [f"- `{r.spec.run_id}`: first {'; then '.join(r.summary['retried'])}; "
                  f"finally {r.outcome}" for r in retried]
        lines.append("")

    # Paper cases.
    paper_cases = [c for c in run.cases if CASES[c].paper and "mpc" in agg.get(c, {})]
    if paper_cases:
        lines += ["## The paper's cases (paper profile: N = 5, Ts = 0.1 s; controller mpc)", ""]
        for case in paper_cases:
            v = paper_verdicts(agg, case)
            lines += [f"### {case}: {CASES[case].description}", "",
                      f"Reproduce: {_case_command(run, case, ['mpc'])}", ""]
            s = lambda k, **kw: _cell(_get(agg, case, "mpc", k), **kw)  # noqa: E731
            gust = case == "paper-gust"
            h = HOW_MEASURED
            rows = [
                ("10–90 % rise time n / e / d [s]", "< 1 s",
                 " / ".join(s(f"rise_time_s.{a}") for a in "ned"), _yes(v["rise_met"]),
                 h["rise"]),
                ("lead n / e / d [s]", "not reported",
                 " / ".join(s(f"lead_s.{a}") for a in "ned"), "", h["lead"]),
                ("overshoot n / e / d [cm]", "0 or within 10 cm",
                 " / ".join(s(f"overshoot_m.{a}", scale=100, digits=1) for a in "ned"),
                 _yes(v["overshoot_met"]), h["overshoot"]),
                ("settling time 2 % n / e / d [s]", "not reported",
                 " / ".join(s(f"settling_2pct_s.{a}") for a in "ned"), "", h["settling"]),
                ("settling time ±5 cm n / e / d [s]", "not reported",
                 " / ".join(s(f"settling_5cm_s.{a}") for a in "ned"), "", h["settling"]),
                ("disturbance rejected", "all rejected",
                 f"ss error {s('ss_error_3d_m', scale=100, digits=1)} cm", _yes(v["rejected"]),
                 h["rejected"]),
                *([("gust: peak 3-D error [cm] / recovery to 5 cm [s]", "not reported",
                    f"{s('disturbance_peak_m', scale=100, digits=1)} / "
                    f"{s('disturbance_recovery_s')}", "", h["gust"])] if gust else []),
                ("offset at the end (ss error 3-D) [cm]",
                 "none after the gust" if gust else "some remains (future work: LQI)",
                 s("ss_error_3d_m", scale=100, digits=1), "", h["offset"]),
                ("peak roll / pitch input [deg]", "≈ 30°", s("input_peak_deg", digits=1), "",
                 h["inputs"]),
                ("roll / pitch input at the end [deg]",
                 "back to zero" if gust else ("≈ 5°, non-zero" if case == "paper-constant"
                                              else "non-zero"),
                 s("input_final_deg", digits=1), "", h["inputs"]),
                ("Δc at the end [N]", "≈ −0.5 (does not follow from Eq. 1)",
                 s("dc_final_n", digits=2), "", h["dc"]),
                ("true tilt: peak / held at the end [deg]", "not reported",
                 f"{s('max_tilt_deg', digits=1)} / {s('final_tilt_deg', digits=1)}", "",
                 h["tilt"]),
                ("hold RMS 3-D [cm]", "not reported", s("hold_rms_3d_m", scale=100, digits=1),
                 "", h["hold"]),
                ("attitude loop: lag [ms] / error RMS [deg]", "ideal (assumed)",
                 f"{s('attitude_lag_ms', digits=0)} / {s('attitude_error_rms_deg', digits=1)}",
                 "", h["attitude"]),
            ]
            lines += _table(("figure", "paper", f"measured ({_seeds_text(run)})", "verdict",
                             "how measured"), rows)

    # Controller comparison.
    lines += ["## Controllers in identical conditions", "",
              "Same plant seed, same mission, same wind for every controller of a case. "
              "Ratios are to pid (PX4-style cascaded position control) on the same case. "
              "The *preview* column says who sees the reference ahead: the MPC its N rows, "
              "lqr-preview the same rows (the optimal preview controller of the LQR's cost), "
              "pid-preview its setpoint `pid_preview_s` ahead; lqr and pid only the current "
              "reference. A controller with preview starts a step before it comes (its "
              "*lead*).", ""]
    for case in run.cases:
        if case not in agg:
            continue
        by = agg[case]
        ctls = [c for c in run.controllers if c in by]
        key = "hold_rms_3d_m" if CASES[case].kind != "waypoints" else "rms_3d_m"
        pid = _median(agg, case, "pid", key)
        lines += [f"### {case}: {CASES[case].description}", "",
                  f"Reproduce: {_case_command(run, case, ctls)}", ""]
        rows = []
        for ctl in ctls:
            s = lambda k, **kw: _cell(_get(agg, case, ctl, k), **kw)  # noqa: E731
            rise = max((_median(agg, case, ctl, f"rise_time_s.{a}") for a in "ned"),
                       key=lambda x: -1 if math.isnan(x) else x)
            ratio = _median(agg, case, ctl, key) / pid if math.isfinite(pid) else float("nan")
            vel = sum(_median(agg, case, ctl, f"vel_violation_s.{a}") for a in "ned")
            outcomes = sorted({r.outcome for r in main if r.spec.case == case
                               and r.spec.controller == ctl})
            rows.append((ctl, "yes" if PREVIEW.get(ctl) else "no", "; ".join(outcomes),
                         _num(rise), s("lead_s.n"),
                         s("overshoot_m.n", scale=100, digits=1),
                         s("ss_error_3d_m", scale=100, digits=2),
                         s("rms_3d_m", scale=100, digits=1), s("hold_rms_3d_m", scale=100,
                                                               digits=1),
                         s("hold_max_3d_m", scale=100, digits=1),
                         s("max_tilt_deg", digits=1), s("max_tilt_flight_deg", digits=1),
                         _num(vel, 2), s("tilt_violation_s"), _num(ratio)))
        lines += _table(("controller", "preview", "outcome", "worst rise [s]", "lead n [s]",
                         "overshoot n [cm]",
                         "ss error [cm]",
                         "RMS [cm]", "hold RMS [cm]", "hold max [cm]", "max tilt mission [deg]",
                         "max tilt flight [deg]",
                         "time over 2 m/s [s]", "time over 30° [s]",
                         f"{'hold RMS' if key == 'hold_rms_3d_m' else 'RMS'} / pid"), rows)

    # Claims.
    oc = offset_claim(agg)
    lines += _claim_section(
        "Offset-free MPC against the steady offset", oc,
        "Not evaluated (needs paper-constant or breeze-hover with mpc-offset-free).",
        ("case", *(f"{c} ss error [cm]" for c in run.controllers),
         "offset expected without integral action [cm]", "claim"),
        [(row["case"], *(_cm(row["ss_error_3d_m"].get(c, math.nan), 2) for c in run.controllers),
          _cm(row["expected_plain_offset_m"], 2), _yes(row["met"])) for row in oc["rows"]],
        lambda: _offset_explanation(run, agg, oc),
        "steady-state error = mean 3-D error over the last 1 s of the hold, plant ground truth; "
        "the expected offset from the MPC's own LQR gain and the plant's constant force")
    dr = dryden_ratios(agg)
    lines += _claim_section(
        "Dryden turbulence: RMS relative to pid", dr, "Not evaluated (needs a Dryden case with pid).",
        ("case", "figure", *(f"{c} / pid" for c in run.controllers), "offset-free ≤ 0.5"),
        [(row["case"], row["figure"].replace("_3d_m", " 3-D"),
          *(_num(row["ratio_to_pid"].get(c, math.nan)) + f" ({_cm(row['rms_m'].get(c, math.nan))} cm)"
            for c in run.controllers),
          _yes(row["offset_free_met"])) for row in dr["rows"]],
        lambda: _dryden_explanation(run, agg, dr),
        "hold RMS (hovers) or mission RMS (square) of the 3-D error on the plant's ground "
        "truth, each controller over pid's on the same seed and wind")

    # Timing.
    lines += ["## Timing", "",
              f"Per controller over its flights, {_pace_text(run)} (solve "
              "and state age are wall milliseconds; the loop rate is per second of vehicle "
              "time; setpoint inter-arrival is measured at the plant, in simulated time, from "
              "the ground-truth `sp_rx_t_s`, and includes MAVSDK's own 20 Hz re-sends; the attitude "
              "lag is how far the plant's true attitude trails the setpoint it tracks, over the "
              "mission — the paper assumes none). Medians over flights; max and sums over all "
              "flights.", ""]
    rows = []
    for label, rs in _timing_groups(run):
        m = lambda k: stat([r.metrics.get(k, math.nan) for r in rs])  # noqa: E731
        rows.append((label, str(len(rs)), _num(m("solve_ms_p50").median),
                     _num(m("solve_ms_p99").median), _num(m("solve_ms_max").max),
                     _num(m("loop_rate_hz").median, 1),
                     str(int(sum(r.metrics.get("missed_deadlines", 0) for r in rs))),
                     str(int(sum(r.metrics.get("fallbacks", 0) for r in rs))),
                     _num(m("state_age_ms_p50").median, 1),
                     _num(m("sp_interval_ms_p50").median, 1), _num(m("sp_jitter_ms").median, 1),
                     _num(m("sp_gap_ms_max").max, 0), _num(m("loop_period_ms_max").max, 0),
                     _num(m("attitude_lag_ms").median, 0),
                     _num(m("attitude_error_rms_deg").median, 1),
                     str(int(sum(r.metrics.get("relaxed_steps", 0) for r in rs))),
                     str(int(sum(r.metrics.get("timing_degraded", 0) for r in rs))),
                     str(int(sum(r.metrics.get("failsafe", 0) for r in rs)))))
    lines += _table(("controller", "flights", "solve p50 [ms]", "solve p99 [ms]",
                     "solve max [ms]", "loop [Hz]", "missed deadlines", "fallbacks",
                     "state age p50 [ms]", "sp interval p50 [ms]", "sp jitter σ [ms]",
                     "longest sp gap [ms]", "longest loop period [ms]",
                     "attitude lag [ms]", "attitude error RMS [deg]", "relaxed terminal set",
                     "degraded flights",
                     "failsafes"), rows)

    # Checks.
    deltas = check_deltas(run)
    lines += ["## Reproducibility and speed-factor faithfulness", ""]
    if not deltas:
        lines += ["No checks were flown (`--checks none`).", ""]
    else:
        lines += ["Each check flies a flight of the table again with the same seed: `repeat` "
                  "at the same speed factor, `speed-1` in real time. The columns give "
                  "|difference| from the table's flight; tolerances in parentheses.", ""]
        keys = ["rise_time_s.n", "overshoot_m.n", "ss_error_3d_m", "rms_3d_m", "hold_rms_3d_m",
                "max_3d_m", "max_tilt_deg"]
        rows = []
        for d in deltas:
            rows.append((d["check"], d["case"], d["controller"], str(d["seed"]),
                         f"{d['reference_speed_factor']:g} → {d['speed_factor']:g}",
                         *(_delta(d, k) for k in keys),
                         "yes" if d["all_within"] else "**no**"))
        lines += _table(("check", "case", "controller", "seed", "speed", *(
            f"{k} ({_tol(k)})" for k in keys), "within"), rows)
    if figures:
        lines += ["## Figures", ""]
        lines += [f"![{Path(f).stem}](figures/{Path(f).name})" for f in figures]
        lines.append("")
    return "\n".join(lines)


def _unit(key: str) -> str:
    base = key.split(".")[0]
    return "m" if base.endswith("_m") else ("s" if base.endswith("_s") else "deg")


def _tol(key: str) -> str:
    t = CHECK_TOLERANCE[key]
    return {"m": f"{100 * t:g} cm", "s": f"{t:g} s", "deg": f"{t:g}°"}[_unit(key)]


def _delta(d: dict, key: str) -> str:
    v = d["delta"][key]
    if not math.isfinite(v):
        return "—"
    return {"m": f"{100 * v:.2f} cm", "s": f"{v:.3f} s", "deg": f"{v:.2f}°"}[_unit(key)]


def _timing_groups(run: EvaluationRun):
    main = [r for r in _main_results(run) if r.ok]
    for ctl in run.controllers:
        rs = [r for r in main if r.spec.controller == ctl]
        if rs:
            yield ctl, rs
    real_time = [r for r in run.results if r.spec.purpose == "speed-1" and r.ok]
    for ctl in run.controllers:
        rs = [r for r in real_time if r.spec.controller == ctl]
        if rs:
            yield f"{ctl} (speed factor 1)", rs


SETTLED_HOLD_STD_M = 0.02
"""A controller whose error moves more than this (2 cm std over the hold) about its mean in
steady wind has not reached a steady state."""


def _why_not_settled(run: EvaluationRun, agg, case: str, ctl: str) -> str:
    outcomes = sorted({r.outcome for r in _main_results(run)
                       if r.spec.case == case and r.spec.controller == ctl})
    hold = _median(agg, case, ctl, "hold_std_3d_m")
    if outcomes and outcomes != ["landed"]:
        return f"{ctl} did not complete the flight ({'; '.join(outcomes)})"
    if math.isfinite(hold) and hold > SETTLED_HOLD_STD_M:
        return (f"{ctl} did not settle (error σ {_cm(hold)} cm about its mean over the hold, "
                f"max tilt {_num(_median(agg, case, ctl, 'max_tilt_deg'), 1)}°)")
    return ""


def _offset_explanation(run: EvaluationRun, agg, oc: dict) -> str:
    parts = []
    for row in oc["rows"]:
        ss = row["ss_error_3d_m"]
        of = ss.get("mpc-offset-free", math.nan)
        bits = [f"In {row['case']} offset-free MPC ends {_cm(of, 2)} cm from the target "
                f"({'under' if row['offset_free_below_1cm'] else 'not under'} 1 cm)"]
        for ctl, kept in row["others_keep_offset"].items():
            bits.append(f"{ctl} {'keeps' if kept else 'does not keep'} an offset "
                        f"({_cm(ss[ctl], 2)} cm)")
        reasons = [w for c in ("mpc-offset-free", "mpc", "lqr") if c in ss
                   and (w := _why_not_settled(run, agg, row["case"], c))]
        if reasons:
            bits.append("why: " + "; ".join(reasons))
        parts.append("; ".join(bits) + ".")
    why = (" Plain MPC and LQR regulate to the reference with no model of the wind, so a "
           "constant force is balanced only by a standing position error; the offset-free "
           "observer estimates the acceleration disturbance and shifts the steady-state target "
           "to cancel it — when the loop settles.")
    return " ".join(parts) + why


def _dryden_explanation(run: EvaluationRun, agg, dr: dict) -> str:
    parts = []
    for row in dr["rows"]:
        r = row["ratio_to_pid"].get("mpc-offset-free", math.nan)
        text = (f"{row['case']}: offset-free MPC at {_num(r)}× pid "
                f"({'meets' if row['offset_free_met'] else 'misses'} the 0.5× goal")
        if not math.isfinite(r):
            text += ", not flown" if "mpc-offset-free" not in agg.get(row["case"], {}) else ""
        why = _why_not_settled(run, agg, row["case"], "mpc-offset-free")
        if not row["offset_free_met"] and why and "did not complete" in why:
            text += f"; {why}"
        parts.append(text + ")")
    return "; ".join(parts) + "."


# --------------------------------------------------------------------------------------------
# JSON and files


def _json_float(v):
    if isinstance(v, float) and not math.isfinite(v):
        return None
    return v


def _clean(obj):
    if isinstance(obj, dict):
        return {str(k): _clean(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_clean(v) for v in obj]
    if isinstance(obj, (float, np.floating)):
        return _json_float(float(obj))
    if isinstance(obj, (np.integer,)):
        return int(obj)
    if isinstance(obj, (np.bool_,)):
        return bool(obj)
    if isinstance(obj, Stat):
        return obj.to_json()
    return obj


def results_json(run: EvaluationRun) -> dict:
    """Everything as JSON-ready data (NaN → null; log paths reduced to file names)."""
    agg = aggregate(run)
    flights = []
    for r in run.results:
        d = r.to_json()
        for k in ("flight_log", "truth_log"):
            d[k] = Path(d[k]).name if d[k] else ""
        d.get("summary", {}).pop("log_path", None)
        flights.append(d)
    return _clean({
        "command": run.command, "commit": run.commit, "speed_factor": run.speed_factor,
        "jobs": run.jobs, "seeds": run.seeds, "cases": run.cases,
        "controllers": run.controllers, "wall_s": run.wall_s,
        "load_average": list(run.load_average),
        "aggregates": agg,
        "paper": {c: paper_verdicts(agg, c) for c in run.cases if c.startswith("paper")},
        "offset_free_claim": offset_claim(agg),
        "dryden_ratios": dryden_ratios(agg),
        "checks": check_deltas(run),
        "check_tolerance": CHECK_TOLERANCE,
        "flights": flights,
    })


def _git_commit() -> str:
    try:
        out = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True,
                             text=True, timeout=5, cwd=Path(__file__).resolve().parent)
        return out.stdout.strip() if out.returncode == 0 else ""
    except (OSError, subprocess.SubprocessError):
        return ""


def _label(r: "FlightResult") -> str:
    if r.outcome == "landed":
        return r.spec.controller
    return f"{r.spec.controller} ({r.outcome.split(':')[0]})"


def evaluation_figures(run: EvaluationRun, fig_dir: str | Path) -> list[Path]:
    """Fig. 4 counterparts (paper cases, mpc) and one controller overlay per case.

    Drawn from the first seed's main flights; needs their logs on disk.
    """
    from companion.evaluation.logs import read_flight_log, read_ground_truth
    from companion.evaluation.plot import cases_figure, controllers_figure, save_figure

    fig_dir = Path(fig_dir)
    first = run.seeds[0]
    flights = {(r.spec.case, r.spec.controller): r for r in _main_results(run)
               if r.ok and r.spec.seed == first}
    cache: dict[str, tuple] = {}

    def logs_of(r: "FlightResult"):
        if r.spec.run_id not in cache:
            cache[r.spec.run_id] = (read_flight_log(r.flight_log), read_ground_truth(r.truth_log))
        return cache[r.spec.run_id]

    written: list[Path] = []
    paper = [c for c in run.cases if CASES[c].paper and (c, "mpc") in flights]
    if paper:
        columns = [(c, *logs_of(flights[(c, "mpc")])) for c in paper]
        written.append(save_figure(cases_figure(columns, "positions"),
                                   fig_dir / "fig4a-positions.png"))
        written.append(save_figure(cases_figure(columns, "inputs"), fig_dir / "fig4b-inputs.png"))
    for case in run.cases:
        runs = [(_label(flights[(case, ctl)]), *logs_of(flights[(case, ctl)]))
                for ctl in run.controllers if (case, ctl) in flights]
        if len(runs) < 2:
            continue
        step = CASES[case].kind == "step"
        quantity = "position" if step else "error"
        title = (f"{case}: {CASES[case].description} — controllers, seed {first} "
                 f"(plant truth)")
        fig = controllers_figure(runs, quantity=quantity, title=title,
                                 origin="step" if step else "mission")
        written.append(save_figure(fig, fig_dir / f"controllers-{case}.png"))
        cache.clear()
    return written


def write_outputs(run: EvaluationRun, out_dir: str | Path) -> list[Path]:
    """Write results.json, figures/*.png and results.md into ``out_dir``; returns the paths."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    if not run.commit:
        run.commit = _git_commit()
    figures = evaluation_figures(run, out / "figures")
    json_path = out / "results.json"
    json_path.write_text(json.dumps(results_json(run), indent=1, allow_nan=False) + "\n")
    md_path = out / "results.md"
    md_path.write_text(render_markdown(run, [str(f) for f in figures]))
    return [md_path, json_path, *figures]
