"""``companion bench``: MPC solve-time distribution over closed-loop steps, per horizon.

Flies the vehicle the tuning's model describes (the linear model, exact ZOH, its inputs delayed
as on the link the controller compensates for, roll and pitch following as the model's attitude
lag: ``DelayedPlant.for_tuning``) in zero-mean Gaussian
force wind through the paper's manoeuvre repeated (hover -> +1 m north, east and up -> back,
every 5 s: ``step``) or the same corners joined by 1 m/s ramps with preview (``ramp``), and times every ``Controller.step`` with ``time.perf_counter`` (this command is a
shell; the controllers themselves never read a clock). Prints p50/p99/max per configuration
and the growth with N; ``--json FILE`` also writes the figures.
"""

from __future__ import annotations

import argparse
import dataclasses
import itertools
import json
import math
import os
import platform
import sys
import time

import numpy as np

from companion.control.factory import make_controller
from companion.control.interface import reference_row_count
from companion.control.mpc import MpcController
from companion.evaluation.loop_floor import floor_line, loop_floor
from companion.evaluation.plain_qp import PlainQp
from companion.flight.mission import stage_means
from companion.control.model import LinearModel, attitude_model, linear_model, step as model_step
from companion.control.tuning import Tuning, TuningError, load_tuning

HORIZONS = (5, 10, 20, 50, 100)
CONFIGS = (  # (label, controller name, terminal_set)
    ("terminal=hard", "mpc", "hard"),
    ("terminal=none", "mpc", "none"),
    ("terminal=hard+observer", "mpc-offset-free", "hard"),
)
WIND_SIGMA_N = 0.1


SCENARIOS = ("step", "ramp")
_CORNER = np.array([1.0, 1.0, -1.0])
_RAMP_SPEED_MPS = 1.0


def bench_reference(scenario: str, t_s: float, ts_s: float, rows: int) -> np.ndarray:
    """(rows, 6) reference preview at ``t_s`` over stages of ``ts_s``, averaged per stage as the
    flight loop's (:func:`companion.flight.mission.stage_means`): the paper's 1 m step on every axis,
    back and forth every 5 s (``step``), or the same corners joined by 1 m/s ramps (``ramp``)."""
    return stage_means(lambda times: _scenario_states(scenario, times), t_s, ts_s, rows)


def _scenario_states(scenario: str, times: np.ndarray) -> np.ndarray:
    """(len, 6) reference states of a bench scenario at ``times`` (s)."""
    if scenario == "step":
        at_corner = (times // 5.0).astype(int) % 2 == 0
        rows = np.zeros((times.size, 6))
        rows[at_corner, :3] = _CORNER
        return rows
    phase = times % 10.0
    ramp_s = 1.0 / _RAMP_SPEED_MPS
    frac = np.clip(phase / ramp_s, 0, 1) - np.clip((phase - 5.0) / ramp_s, 0, 1)
    moving = np.where((phase < ramp_s), 1.0, np.where((phase >= 5.0) & (phase < 5.0 + ramp_s), -1.0, 0.0))
    return np.hstack([frac[:, None] * _CORNER, (moving * _RAMP_SPEED_MPS)[:, None] * _CORNER])


class DelayedPlant:
    """The vehicle the controller's model describes, without its errors: the linear model
    (exact ZOH) whose roll and pitch setpoints take effect ``delay_s`` after they are sent and
    are then followed by the actual attitude as a first-order lag of ``attitude_time_constant_s``
    (0: at once, the paper's ideal attitude loop), and whose thrust takes effect
    ``thrust_delay_s`` after it is sent. Without the delay the compensation predicts a motion
    that never happens and the loop chatters at the rate bound; without the lag a controller
    that models it overdrives the tilt into a ±30° limit cycle."""

    def __init__(self, mass_kg: float, delay_s: float, attitude_time_constant_s: float = 0.0,
                 thrust_delay_s: float | None = None) -> None:
        self.mass_kg, self.tau_s = mass_kg, attitude_time_constant_s
        self._delays = (delay_s, delay_s, delay_s if thrust_delay_s is None else thrust_delay_s)
        # per channel: (effective from s, value), the first one acting since ever
        self._inputs: list[list[tuple[float, float]]] = [[(-math.inf, 0.0)] for _ in range(3)]
        self._attitude = np.zeros(2)
        """The actual roll and pitch (rad), when the attitude lags its setpoint."""
        self._models: dict[float, LinearModel] = {}  # ZOH model per piece length (s)

    @classmethod
    def for_tuning(cls, tuning: Tuning) -> "DelayedPlant":
        """The plant ``tuning``'s prediction model describes (its delays and attitude lag)."""
        return cls(tuning.mass_kg, tuning.latency_s, tuning.attitude_time_constant_s,
                   tuning.thrust_latency_s)

    def _model(self, duration_s: float) -> LinearModel:
        key = round(duration_s, 9)
        if key not in self._models:
            self._models[key] = (attitude_model(self.mass_kg, key, self.tau_s) if self.tau_s > 0.0
                                 else linear_model(self.mass_kg, key, "zoh"))
        return self._models[key]

    def _acting(self, channel: int, t_s: float) -> float:
        return [v for at, v in self._inputs[channel] if at <= t_s + 1e-12][-1]

    def advance(self, x: np.ndarray, t_s: float, dt_s: float, u: np.ndarray, d_mps2: np.ndarray) -> np.ndarray:
        """Send ``u`` at ``t_s`` and integrate over ``[t_s, t_s + dt_s)``; ``x`` (6,) NED."""
        end = t_s + dt_s
        cuts = {t_s, end}
        for c, (queue, delay) in enumerate(zip(self._inputs, self._delays)):
            queue.append((t_s + delay, float(u[c])))
            while len(queue) > 1 and queue[1][0] <= t_s:
                queue.pop(0)
            cuts.update(at for at, _ in queue[1:] if t_s < at < end)
        edges = sorted(cuts)
        state = np.asarray(x, float)
        if self.tau_s > 0.0:
            state = np.concatenate([state, self._attitude])
        for a, b in zip(edges[:-1], edges[1:]):
            if b - a > 1e-12:
                u_piece = np.array([self._acting(c, a) for c in range(3)])
                state = model_step(self._model(b - a), state, u_piece, d_mps2)
        self._attitude = state[6:8].copy() if self.tau_s > 0.0 else self._attitude
        return state[:6]


def fly_closed_loop(controller, tuning: Tuning, steps: int, seed: int = 0, scenario: str = "step"):
    """Fly ``steps`` control periods on the delayed linear plant in Gaussian force wind; yield
    ``(x, reference, u_prev, output, seconds)`` per step, ``seconds`` being the wall time of
    ``controller.step`` alone (what the caller does between steps is not timed)."""
    plant = DelayedPlant.for_tuning(tuning)
    rng = np.random.default_rng(seed)
    x, u = np.zeros(6), np.zeros(3)
    for k in range(steps):
        reference = bench_reference(scenario, k * tuning.control_dt_s, tuning.ts_s,
                                    reference_row_count(tuning))
        t0 = time.perf_counter()
        out = controller.step(x, reference, u)
        seconds = time.perf_counter() - t0
        yield x, reference, u, out, seconds
        u = out.u
        x = plant.advance(x, k * tuning.control_dt_s, tuning.control_dt_s, u,
                          rng.normal(0.0, WIND_SIGMA_N, 3) / tuning.mass_kg)


def closed_loop_times(tuning: Tuning, name: str, steps: int, seed: int = 0, scenario: str = "step") -> dict:
    """Time ``steps`` closed-loop controller steps on the delayed linear plant; returns the figures
    of one configuration."""
    controller = make_controller(name, tuning)
    plain = PlainQp(controller) if isinstance(controller, MpcController) else None
    times, iterations, fallbacks, statuses = [], [], 0, {}
    plain_times, plain_iterations = [], []
    for _, _, _, out, seconds in fly_closed_loop(controller, tuning, steps, seed, scenario):
        times.append(seconds)
        iterations.append(out.iterations)
        fallbacks += out.fallback
        statuses[out.status] = statuses.get(out.status, 0) + 1
        if plain is not None and controller.qp_inputs is not None:
            t0 = time.perf_counter()
            _, plain_iter = plain.solve(*controller.qp_inputs)
            plain_times.append(time.perf_counter() - t0)
            plain_iterations.append(plain_iter)
    ms = np.array(times) * 1e3
    it = np.array(iterations)
    reference = {}
    if plain_times:
        plain_ms = np.array(plain_times) * 1e3
        reference = {"plain_p50_ms": float(np.percentile(plain_ms, 50)),
                     "plain_p99_ms": float(np.percentile(plain_ms, 99)),
                     "plain_iter_p50": float(np.percentile(plain_iterations, 50)),
                     "plain_variables": plain.variable_count,
                     "plain_constraints": plain.constraint_count,
                     "p99_over_plain": float(np.percentile(ms, 99) / np.percentile(plain_ms, 99))}
    return {**reference,
        "steps": steps, "p50_ms": float(np.percentile(ms, 50)), "p99_ms": float(np.percentile(ms, 99)),
        "max_ms": float(ms.max()), "mean_ms": float(ms.mean()), "iter_p50": float(np.percentile(it, 50)),
        "iter_p99": float(np.percentile(it, 99)), "iter_max": int(it.max()), "fallbacks": int(fallbacks),
        "statuses": statuses,
        "variables": getattr(controller, "variable_count", None),
        "constraints": getattr(controller, "constraint_count", None),
        "terminal_facets": getattr(getattr(controller, "terminal_set", None), "facets", None),
    }


TIGHT_EPS = 1e-7


def first_move_accuracy(tuning: Tuning, name: str, steps: int, scenario: str = "step") -> dict:
    """How far the applied input of ``tuning``'s tolerances is from a solve to ``TIGHT_EPS``
    of the same step (same state, reference and last input): p50/p99/max of |du| per input."""
    controller = make_controller(name, tuning)
    tight = make_controller(name, dataclasses.replace(
        tuning, osqp_eps_abs=TIGHT_EPS, osqp_eps_rel=TIGHT_EPS, osqp_max_iter=400_000, time_budget_s=10.0))
    errors = np.array([np.abs(out.u - tight.step(x, reference, u_prev).u)
                       for x, reference, u_prev, out, _ in fly_closed_loop(controller, tuning, steps, 0, scenario)])
    return {f"{stat}_{axis}": float(fn(errors[:, i]))
            for stat, fn in (("p50", np.median), ("p99", lambda e: np.percentile(e, 99)), ("max", np.max))
            for i, axis in enumerate(("roll_rad", "pitch_rad", "dc_n"))}


def machine_jitter(samples: int = 2000) -> dict:
    """Wall time of one fixed pure-Python workload (about 0.1 ms), ``samples`` times: this
    machine's own p99/p50, against which the solve-time tail can be read."""
    def work() -> int:
        total = 0
        for i in range(3000):
            total += i * i
        return total
    times = []
    for _ in range(samples):
        t0 = time.perf_counter()
        work()
        times.append(time.perf_counter() - t0)
    us = np.array(times) * 1e6
    p50, p99 = float(np.percentile(us, 50)), float(np.percentile(us, 99))
    return {"p50_us": p50, "p99_us": p99, "p99_over_p50": p99 / p50}


PAPER_GOAL = np.array([1.0, 1.0, -1.0, 0.0, 0.0, 0.0])  # 1 m north, east and up (NED)
PAPER_WINDS = ("calm", "constant", "gust", "gaussian")


def paper_wind_force_n(case: str, t_s: float, rng: np.random.Generator) -> np.ndarray:
    """The paper's winds as forces on every axis: 0.1 N constant, 0.5 N gust 2.5-3.0 s, N(0, 0.1 N)."""
    if case == "constant":
        return np.full(3, 0.1)
    if case == "gust":
        return np.full(3, 0.5 if 2.5 <= t_s < 3.0 else 0.0)
    if case == "gaussian":
        return rng.normal(0.0, WIND_SIGMA_N, 3)
    return np.zeros(3)


def paper_manoeuvre(tuning: Tuning, name: str, wind: str, seconds: float = 5.0, seed: int = 0) -> dict:
    """Hover at the origin -> (1, 1, 1) m on the linear plant: rise time, overshoot, final error.

    The solver's wall-time budget is raised to 1 s so that the figures describe the control law,
    not the machine's load (the solve-time figures are the other table's), and ``latency_s`` is
    0: the linear plant has no delay. Its attitude follows the setpoint as the tuning's model
    says (at once in the paper's profile, the paper's ideal attitude loop; a first-order lag
    in the default one)."""
    tuning = dataclasses.replace(tuning, time_budget_s=max(tuning.time_budget_s, 1.0), latency_s=0.0,
                                 thrust_latency_s=0.0)
    controller = make_controller(name, tuning)
    plant = DelayedPlant.for_tuning(tuning)
    rng = np.random.default_rng(seed)
    x, u = np.zeros(6), np.zeros(3)
    xs, us, not_optimal = [x], [], 0
    for k in range(int(round(seconds / tuning.control_dt_s))):
        out = controller.step(x, PAPER_GOAL, u)
        not_optimal += out.status not in ("optimal", "lqr", "pid")
        u = out.u
        us.append(u)
        x = plant.advance(x, k * tuning.control_dt_s, tuning.control_dt_s, u,
                          paper_wind_force_n(wind, k * tuning.control_dt_s, rng) / tuning.mass_kg)
        xs.append(x)
    xs, us = np.array(xs), np.array(us)
    dt = tuning.control_dt_s
    before_gust = int(2.5 / dt)
    row = {"controller": name, "wind": wind, "not_optimal_steps": int(not_optimal),
           "peak_tilt_deg": float(np.degrees(np.abs(us[:, :2]).max())),
           "peak_speed_mps": float(np.abs(xs[:, 3:]).max())}
    for axis, label in enumerate("ned"):
        frac = xs[:, axis] / PAPER_GOAL[axis]
        reached = np.flatnonzero(frac >= 0.9)
        row[f"rise_{label}_s"] = float((reached[0] - np.argmax(frac >= 0.1)) * dt) if reached.size else math.inf
        row[f"overshoot_{label}_cm"] = float(max(0.0, frac[:before_gust].max() - 1.0) * 100)
        row[f"final_error_{label}_cm"] = float(abs(xs[-1, axis] - PAPER_GOAL[axis]) * 100)
    return row


def paper_table(tuning: Tuning, seconds: float) -> list[dict]:
    """Print and return the paper-manoeuvre figures for every controller and wind."""
    print(f"paper manoeuvre: hover -> 1 m north/east/up, linear plant, {seconds:g} s, control_dt_s="
          f"{tuning.control_dt_s}, N={tuning.horizon_steps}, terminal_set={tuning.terminal_set}")
    print(f"{'controller':16s} {'wind':9s} {'rise n/e/d s':>16s} {'overshoot cm':>17s} {'final err cm':>17s} "
          f"{'tilt deg':>8s} {'|v| m/s':>7s} {'!opt':>4s}")
    rows = []
    for name in ("mpc", "mpc-offset-free", "lqr", "pid"):
        for wind in PAPER_WINDS:
            r = paper_manoeuvre(tuning, name, wind, seconds)
            rows.append(r)
            print(f"{name:16s} {wind:9s} " + "/".join(f"{r[f'rise_{a}_s']:.2f}" for a in "ned").rjust(16)
                  + " " + "/".join(f"{r[f'overshoot_{a}_cm']:.1f}" for a in "ned").rjust(17)
                  + " " + "/".join(f"{r[f'final_error_{a}_cm']:.2f}" for a in "ned").rjust(17)
                  + f" {r['peak_tilt_deg']:8.1f} {r['peak_speed_mps']:7.2f} {r['not_optimal_steps']:4d}")
    return rows


ACCURACY_HORIZON, ACCURACY_STEPS = 20, 600


def _jitter_line(j: dict) -> str:
    return (f"machine jitter (a fixed 0.1 ms workload): p50 {j['p50_us']:.0f} us, p99 {j['p99_us']:.0f} us, "
            f"p99/p50 {j['p99_over_p50']:.2f}")


def growth_exponent(horizons: list[int], values: list[float]) -> float:
    """Least-squares slope of log(value) against log(N): 1 means linear growth."""
    return float(np.polyfit(np.log(horizons), np.log(values), 1)[0])


def main(argv: list[str] | None = None) -> int:
    """Entry point of ``companion bench``."""
    parser = argparse.ArgumentParser(prog="companion bench", description=__doc__.splitlines()[0])
    parser.add_argument("--tuning", default="default", help="profile name or TOML file (default: default)")
    parser.add_argument("--steps", type=int, default=2000, help="closed-loop steps per configuration (default 2000)")
    parser.add_argument("--horizons", default=",".join(map(str, HORIZONS)), help="comma-separated N values")
    parser.add_argument("--scenarios", default=",".join(SCENARIOS),
                        help="reference scenarios: step (the paper's 1 m step every 5 s), ramp (1 m/s ramps)")
    parser.add_argument("--json", metavar="FILE", help="also write the figures as JSON")
    parser.add_argument("--paper", action="store_true",
                        help="instead: the paper's manoeuvre per controller and wind (rise, overshoot, offset)")
    parser.add_argument("--seconds", type=float, default=5.0, help="flight time of --paper (default 5)")
    parser.add_argument("--loop-floor", type=float, metavar="SECONDS",
                        help="instead: a bare 100 Hz asyncio loop with 1 ms of work per tick in a "
                             "worker thread for SECONDS of wall time, the deadlines the host alone misses")
    args = parser.parse_args(argv)
    if args.loop_floor is not None:
        try:
            floor = loop_floor(args.loop_floor)
        except ValueError as exc:
            parser.error(str(exc))
        print(floor_line(floor))
        if args.json:
            with open(args.json, "w") as fh:
                json.dump({"loop_floor": floor, "load_average_end": os.getloadavg()}, fh, indent=2)
        return 0
    base = load_tuning(args.tuning)
    if args.paper:
        rows = paper_table(base, args.seconds)
        if args.json:
            with open(args.json, "w") as fh:
                json.dump({"tuning": args.tuning, "seconds": args.seconds, "paper": rows}, fh, indent=2)
        return 0
    horizons = [int(v) for v in args.horizons.split(",")]
    scenarios = args.scenarios.split(",")
    results = []
    load_start = os.getloadavg()
    print(f"companion bench: {args.steps} closed-loop steps per row, control_dt_s={base.control_dt_s}, "
          f"ts_s={base.ts_s}, latency_s={base.latency_s} (plant delay), eps_abs={base.osqp_eps_abs}, "
          f"eps_rel={base.osqp_eps_rel}, rho={base.osqp_rho}, python {platform.python_version()}, "
          f"load average {load_start[0]:.2f} {load_start[1]:.2f} {load_start[2]:.2f}")
    jitter = [machine_jitter()]
    print(_jitter_line(jitter[0]))
    print(f"{'scenario':8s} {'configuration':24s} {'N':>4s} {'vars':>5s} {'rows':>5s} {'facets':>6s} {'p50 ms':>8s} "
          f"{'p99 ms':>8s} {'max ms':>8s} {'iter p50':>8s} {'iter p99':>8s} {'fallback':>8s}")
    for scenario, (label, name, terminal), n in itertools.product(scenarios, CONFIGS, horizons):
        tuning = dataclasses.replace(base, horizon_steps=n, terminal_set=terminal)
        try:
            row = closed_loop_times(tuning, name, args.steps, scenario=scenario)
        except TuningError as exc:
            print(f"{scenario:8s} {label:24s} {n:4d} skipped: {exc}", flush=True)
            continue
        row.update(scenario=scenario, configuration=label, controller=name, horizon_steps=n,
                   terminal_set=terminal)
        results.append(row)
        print(f"{scenario:8s} {label:24s} {n:4d} {row['variables']:5d} {row['constraints']:5d} "
              f"{row['terminal_facets'] or 0:6d} {row['p50_ms']:8.3f} {row['p99_ms']:8.3f} "
              f"{row['max_ms']:8.3f} {row['iter_p50']:8.0f} {row['iter_p99']:8.0f} {row['fallbacks']:8d}",
              flush=True)
        if "plain_p99_ms" in row:
            print(f"{'':8s} {'  plain QP, same model':24s} {n:4d} {row['plain_variables']:5d} "
                  f"{row['plain_constraints']:5d} {0:6d} {row['plain_p50_ms']:8.3f} "
                  f"{row['plain_p99_ms']:8.3f} {'':8s} {row['plain_iter_p50']:8.0f} {'':8s} "
                  f"{'':8s}  full/plain p99 {row['p99_over_plain']:.2f}", flush=True)
    load_end = os.getloadavg()
    jitter.append(machine_jitter())
    print(f"load average at the end {load_end[0]:.2f} {load_end[1]:.2f} {load_end[2]:.2f}; {_jitter_line(jitter[1])}")
    accuracy = None
    if ACCURACY_HORIZON in horizons:
        tuning = dataclasses.replace(base, horizon_steps=ACCURACY_HORIZON, terminal_set="hard")
        accuracy = first_move_accuracy(tuning, "mpc", ACCURACY_STEPS, scenarios[0])
        print(f"first move against a solve to {TIGHT_EPS:g} ({scenarios[0]}, terminal=hard, N={ACCURACY_HORIZON}, "
              f"{ACCURACY_STEPS} steps): |d roll|, |d pitch| p50 "
              f"{math.degrees(accuracy['p50_roll_rad']):.3f}/{math.degrees(accuracy['p50_pitch_rad']):.3f} deg, "
              f"p99 {math.degrees(accuracy['p99_roll_rad']):.2f}/{math.degrees(accuracy['p99_pitch_rad']):.2f} deg; "
              f"|d dc| p50 {accuracy['p50_dc_n']:.3f} N, p99 {accuracy['p99_dc_n']:.2f} N, max {accuracy['max_dc_n']:.2f} N")
    growth = {}
    if len(horizons) > 1:
        print("growth with N (slope of log p50 vs log N; 1 = linear):")
        for scenario, (label, _, _) in itertools.product(scenarios, CONFIGS):
            rows = [r for r in results if r["configuration"] == label and r["scenario"] == scenario]
            if len(rows) < 2:
                continue
            ns = [r["horizon_steps"] for r in rows]
            slope50 = growth_exponent(ns, [r["p50_ms"] for r in rows])
            slope99 = growth_exponent(ns, [r["p99_ms"] for r in rows])
            ratio = rows[-1]["p50_ms"] / rows[0]["p50_ms"]
            growth[f"{scenario} {label}"] = {"p50_slope": slope50, "p99_slope": slope99,
                                              "p50_ratio_last_first": ratio}
            print(f"  {scenario:8s} {label:24s} slope p50 {slope50:.2f}, p99 {slope99:.2f}; "
                  f"p50 N={ns[-1]} / N={ns[0]} = {ratio:.1f}")
    if args.json:
        with open(args.json, "w") as fh:
            json.dump({"tuning": args.tuning, "steps": args.steps, "results": results, "growth": growth,
                       "load_average_start": load_start, "load_average_end": load_end,
                       "machine_jitter_start": jitter[0], "machine_jitter_end": jitter[1],
                       "first_move_accuracy": accuracy,
                       "python": platform.python_version(), "machine": platform.machine()}, fh, indent=2)
    return 0


if __name__ == "__main__":
    sys.exit(main())
