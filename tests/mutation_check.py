"""Planted errors the test suite must catch: a short mutation check, run as a command.

    python tests/mutation_check.py --list              # the documented list of planted errors
    python tests/mutation_check.py                     # plant each one, run its tests, report
    python tests/mutation_check.py --only NAME [...]   # just these (repeatable)
    python tests/mutation_check.py --all-failures      # no -x: name every test that catches it

For each mutation the repository's files (``git ls-files``: tracked and untracked, not
ignored, as they are in the work tree now) are copied into a temporary directory, one literal
text replacement is made in one file (each pattern must occur exactly once: a mutation whose
pattern has gone stale fails loudly instead of passing silently), and ``pytest -x -q`` runs the
mutation's test files in the copy with the copy first on ``PYTHONPATH``, a fresh O_inf cache
(``COMPANION_CACHE_DIR``: the cache is keyed by the set's inputs, so a mutated algorithm would
otherwise be answered by a set the unmutated one cached) and a small pytest plugin that records
which ``companion`` and ``sitl_plant`` were imported, so that a run that imported the original
packages is an error, not a pass. A mutation is "caught" when its tests fail, "MISSED" when
they pass. Before the mutations the same test files run on an unmutated copy (skip with
``--no-baseline``): they must pass, or a "caught" would mean nothing.

Exit status: 0 if every mutation was caught, 1 if any was missed (or stale, or an error).
This is not part of the pytest run (its name does not match ``test_*.py``); it takes a few
minutes.
"""

from __future__ import annotations

import argparse
import os
import re
import shutil
import subprocess
import sys
import tempfile
import textwrap
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
TIMEOUT_S = 900.0


@dataclass(frozen=True)
class Mutation:
    name: str
    description: str
    path: str  # the one file it changes, relative to the repository root
    replacements: tuple[tuple[str, str], ...]  # literal (old, new), each old exactly once
    tests: tuple[str, ...]  # test files that must catch it


INVARIANT = "companion/control/invariant.py"
MPC = "companion/control/mpc.py"
MODEL = "companion/control/model.py"
SETPOINT = "companion/control/setpoint.py"
OBSERVER = "companion/control/observer.py"
METRICS = "companion/evaluation/metrics.py"

T_INV = ("tests/test_invariant.py", "tests/test_invariant_independent.py")
T_LOOP = ("tests/test_closed_loop.py", "tests/test_closed_loop_nonlinear.py")

MUTATIONS: tuple[Mutation, ...] = (
    Mutation(
        "oinf-no-rate-rows",
        "O_inf built without the input-rate rows |K (A_cl - I) dx| <= du",
        INVARIANT,
        (("    f_mat = np.vstack([eye, -eye, -k, k, rate, -rate])\n"
          "    f_vec = np.concatenate([x_max, x_max, u_max - u_s, u_s - u_min, du_max, du_max])\n",
          "    f_mat = np.vstack([eye, -eye, -k, k])\n"
          "    f_vec = np.concatenate([x_max, x_max, u_max - u_s, u_s - u_min])\n"),),
        T_INV),
    Mutation(
        "oinf-dc-rate-per-second",
        "O_inf's thrust-change bound (dc) in N/s instead of N per prediction step (10x too loose)",
        MPC,
        (("tuning.u_rate_max_per_s * tuning.ts_s)  # the box, as the QP's predicted moves",
          "np.r_[tuning.u_rate_max_per_s[:2] * tuning.ts_s, tuning.dc_rate_max_nps])"
          "  # the box, as the QP's predicted moves"),),
        T_INV),
    Mutation(
        "oinf-rate-over-control-dt",
        "O_inf's rate bounds over the control period control_dt_s, not the prediction step ts_s",
        MPC,
        (("tuning.u_rate_max_per_s * tuning.ts_s)  # the box, as the QP's predicted moves",
          "tuning.u_rate_max_per_s * tuning.control_dt_s)  # the box, as the QP's predicted moves"),),
        T_INV),
    Mutation(
        "oinf-no-matrix-power",
        "Gilbert-Tan recursion adds F A_cl at every step instead of F A_cl^t (stops too early)",
        INVARIANT,
        (("        new_mat = f_mat @ power\n", "        new_mat = f_mat @ a_cl\n"),),
        T_INV),
    Mutation(
        "model-pitch-sign",
        "sign error in B: pitch up accelerates north (dvel_n/dt = +g pitch)",
        MODEL,
        (("    bc[3, 1] = -GRAVITY_MPS2  # pitch -> north\n", "    bc[3, 1] = GRAVITY_MPS2  # pitch -> north\n"),),
        T_LOOP + ("tests/test_model.py",)),
    Mutation(
        "model-thrust-sign",
        "sign error in B: more thrust accelerates down (dvel_d/dt = +dc / m)",
        MODEL,
        (("    bc[5, 2] = -1.0 / mass_kg  # dc -> down\n", "    bc[5, 2] = 1.0 / mass_kg  # dc -> down\n"),),
        T_LOOP + ("tests/test_model.py",)),
    Mutation(
        "setpoint-roll-pitch-swap",
        "roll and pitch swapped in the setpoint conversion (u -> attitude quaternion)",
        SETPOINT,
        (("    roll, pitch, dc = (float(v) for v in u)\n", "    pitch, roll, dc = (float(v) for v in u)\n"),),
        ("tests/test_closed_loop_nonlinear.py", "tests/test_setpoint.py")),
    Mutation(
        "setpoint-yaw-frame",
        "roll/pitch read in the yawed frame (the acceleration they ask for rotated by the "
        "heading) instead of in NED",
        SETPOINT,
        (("    accel = np.array([-GRAVITY_MPS2 * pitch, GRAVITY_MPS2 * roll, -dc / mass_kg])\n",
          "    c, s = math.cos(yaw_rad), math.sin(yaw_rad)\n"
          "    accel = np.array([-GRAVITY_MPS2 * (c * pitch + s * roll),\n"
          "                      GRAVITY_MPS2 * (c * roll - s * pitch), -dc / mass_kg])\n"),),
        ("tests/test_closed_loop_nonlinear.py", "tests/test_setpoint.py")),
    Mutation(
        "metrics-rise-time-clamp",
        "rise time searched only from the step on: a response already past 10 % there gets the "
        "step's sample as its 10 % crossing (written against metrics.py as of this script)",
        METRICS,
        (("    waiting = np.flatnonzero(before_low[:max(horizon, 1)])\n"
          "    if waiting.size == 0:\n"
          "        return nan, nan\n"
          "    t_lo = crossing_time_s(t, v, lo_level, rising=rising, start_index=int(waiting[-1]))\n",
          "    first = 0 if t_step_s is None else int(np.searchsorted(t, t_step_s, side=\"left\"))\n"
          "    t_lo = crossing_time_s(t, v, lo_level, rising=rising, start_index=min(first, t.size - 1))\n"),),
        ("tests/test_metrics.py",)),
    Mutation(
        "mpc-terminal-cost-q",
        "terminal cost Q instead of the Riccati solution P_inf (quadratic and linear terms)",
        MPC,
        (("        blocks = [q] * n + [p] + [w * r for w in self._input_weights]\n",
          "        blocks = [q] * n + [q] + [w * r for w in self._input_weights]\n"),
         ("self._q_mat, self._r_mat, self._p_terminal = self._q_full, t.r, self.terminal_cost",
          "self._q_mat, self._r_mat, self._p_terminal = self._q_full, t.r, self._q_full")),
        ("tests/test_mpc.py",) + T_LOOP),
    Mutation(
        "mpc-horizon-off-by-one",
        "the QP's dynamics rows stop one step short: x_N is not tied to x_{N-1}, u_{N-1}",
        MPC,
        (("        for k in range(n):\n            r0 = NX * (k + 1)\n",
          "        for k in range(n - 1):\n            r0 = NX * (k + 1)\n"),),
        ("tests/test_mpc.py",) + T_LOOP),
    Mutation(
        "observer-disturbance-sign",
        "offset-free observer models the disturbance with the wrong sign (x+ = A x + B u - Bd d)",
        OBSERVER,
        (("        self._a = np.block([[m.a, m.bd], [np.zeros((3, STATE_SIZE)), np.eye(3)]])\n",
          "        self._a = np.block([[m.a, -m.bd], [np.zeros((3, STATE_SIZE)), np.eye(3)]])\n"),),
        ("tests/test_observer.py",) + T_LOOP),
    Mutation(
        "mpc-first-stage-ts",
        "the first stage predicted over ts_s though the move is applied for one control period",
        MPC,
        (("        self.first_model = self.model if dt_c == tuning.ts_s else self._model_over(dt_c)\n",
          "        self.first_model = self.model\n"),),
        ("tests/test_closed_loop.py", "tests/test_mpc.py")),
    Mutation(
        "velocity-bias-sign",
        "the velocity bias added to the vehicle's velocity instead of removed",
        "companion/control/velocity_bias.py",
        (("        return v - self.bias_mps\n", "        return v + self.bias_mps\n"),),
        ("tests/test_velocity_bias.py", "tests/test_state_feed.py")),
    Mutation(
        "px4-step-from-mission-start",
        "companion px4 times each step from the mission's start instead of the waypoint change",
        "companion/evaluation/px4_sitl.py",
        (("t_s[window], pos_m[window, k], t_step_s=seg.t_start_s,",
          "t_s[window], pos_m[window, k], t_step_s=tm[0],"),),
        ("tests/test_px4_figures.py",)),
    Mutation(
        "limit-cycle-reversals",
        "the supervisor counts repeats of the saturated sign instead of its reversals",
        "companion/control/supervisor.py",
        (("    return sum(1 for a, b in zip(nonzero, nonzero[1:]) if a != b)",
          "    return sum(1 for a, b in zip(nonzero, nonzero[1:]) if a == b)"),),
        ("tests/test_supervisor.py",)),
    Mutation(
        "latency-inputs-newest-first",
        "the inputs in flight replayed over the latency newest first",
        MODEL,
        (("        newest_first = list(reversed(self._inputs))\n",
          "        newest_first = list(self._inputs)\n"),),
        ("tests/test_model.py", "tests/test_latency.py")),
    Mutation(
        "latency-thrust-on-attitude-delay",
        "the thrust in flight replayed over the attitude's delay instead of its own",
        MODEL,
        (("        delays = (latency_s, thrust_latency_s)\n",
          "        delays = (latency_s, latency_s)\n"),),
        ("tests/test_model.py",)),
    Mutation(
        "observer-delay-whole-periods-dropped",
        "the disturbance observer takes every input as sent less than a period before it acts",
        OBSERVER,
        (("        u_new = np.array([newest_first[n][c] for c, n in enumerate(self._periods)])\n"
          "        u_old = np.array([newest_first[n + 1][c] for c, n in enumerate(self._periods)])\n",
          "        u_new = np.array([newest_first[0][c] for c, n in enumerate(self._periods)])\n"
          "        u_old = np.array([newest_first[1][c] for c, n in enumerate(self._periods)])\n"),),
        ("tests/test_observer.py", "tests/test_latency.py")),
    Mutation(
        "pid-derivative-unfiltered",
        "the PID's D term on the raw velocity difference (PX4's MPC_VELD_LP filter left out)",
        "companion/control/baselines.py",
        (("        self._deriv_alpha = dt / (dt + 1.0 / (2.0 * math.pi * lp_hz)) if lp_hz > 0.0 else 1.0",
          "        self._deriv_alpha = 1.0"),),
        ("tests/test_baselines.py", "tests/test_pid_replays_px4.py")),
    Mutation(
        "limit-cycle-thrust-unwatched",
        "the supervisor watching roll and pitch only, not the thrust",
        "companion/control/supervisor.py",
        (("        u = np.asarray(u, float)[:3]\n",
          "        u = np.asarray(u, float)[:3] * np.array([1.0, 1.0, 0.0])\n"),),
        ("tests/test_supervisor.py",)),
)

_GUARD_PLUGIN = textwrap.dedent('''
    """Records which companion and sitl_plant the pytest run imported (mutation_check)."""
    import os
    import sys


    def pytest_sessionfinish(session, exitstatus):
        with open(os.environ["MUTATION_CHECK_IMPORTS"], "w") as fh:
            for name in ("companion", "sitl_plant"):
                mod = sys.modules.get(name)
                fh.write(f"{name}\\t{getattr(mod, '__file__', '') if mod else ''}\\n")
''')


def repo_files() -> list[str]:
    out = subprocess.run(["git", "ls-files", "-z", "--cached", "--others", "--exclude-standard"],
                         cwd=ROOT, check=True, capture_output=True).stdout
    return sorted({p for p in out.decode().split("\0") if p and (ROOT / p).is_file()})


def make_copy(dest: Path) -> Path:
    repo = dest / "repo"
    for rel in repo_files():
        target = repo / rel
        target.parent.mkdir(parents=True, exist_ok=True)
        shutil.copy2(ROOT / rel, target)
    return repo


def apply(mutation: Mutation, repo: Path) -> None:
    path = repo / mutation.path
    text = path.read_text()
    for old, new in mutation.replacements:
        count = text.count(old)
        if count != 1:
            raise StaleMutation(f"{mutation.name}: pattern found {count} times in {mutation.path} "
                                f"(expected once; re-point the mutation): {old.strip()[:70]!r}")
        text = text.replace(old, new)
    path.write_text(text)


class StaleMutation(RuntimeError):
    pass


@dataclass
class Outcome:
    name: str
    verdict: str  # caught | MISSED | STALE | ERROR | passes | FAILS
    detail: str
    seconds: float


def run_tests(repo: Path, work: Path, tests: tuple[str, ...], stop_first: bool) -> tuple[int, str, str]:
    """pytest in the copy; (exit code, output, import problem or '')."""
    guard_dir = work / "guard"
    guard_dir.mkdir(exist_ok=True)
    (guard_dir / "_mutation_guard.py").write_text(_GUARD_PLUGIN)
    imports = work / "imports.txt"
    cache = work / "cache"
    env = dict(os.environ)
    env.update(PYTHONPATH=os.pathsep.join([str(repo), str(guard_dir)]), COMPANION_CACHE_DIR=str(cache / "oinf"),
               XDG_CACHE_HOME=str(cache), MUTATION_CHECK_IMPORTS=str(imports), PYTHONDONTWRITEBYTECODE="1")
    cmd = [sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", "-p", "_mutation_guard", "-rf",
           *(["-x"] if stop_first else []), *tests]
    try:
        proc = subprocess.run(cmd, cwd=repo, env=env, capture_output=True, text=True, timeout=TIMEOUT_S)
    except subprocess.TimeoutExpired:
        return -1, f"timed out after {TIMEOUT_S:.0f} s", ""
    output = proc.stdout + proc.stderr
    problem = ""
    if imports.exists():
        for line in imports.read_text().splitlines():
            name, _, file = line.partition("\t")
            if file and not Path(file).resolve().is_relative_to(repo.resolve()):
                problem = f"{name} was imported from outside the copy: {file}"
    elif proc.returncode in (0, 1):
        problem = "the import guard did not report"
    return proc.returncode, output, problem


def failed_tests(output: str) -> list[str]:
    return re.findall(r"^(?:FAILED|ERROR) (\S+)", output, flags=re.MULTILINE)


def describe_failures(test_ids: list[str]) -> str:
    """Per test file: how many tests failed, and the first of them."""
    by_file: dict[str, list[str]] = {}
    for test_id in test_ids:
        file, _, name = test_id.partition("::")
        by_file.setdefault(file, []).append(name)
    return "; ".join(f"{Path(file).name}: {len(names)} failed, e.g. {names[0]}" for file, names in by_file.items())


def summary_line(output: str) -> str:
    lines = [ln for ln in output.strip().splitlines() if ln.strip()]
    return lines[-1].strip("= ") if lines else ""


def check_mutation(mutation: Mutation, stop_first: bool) -> Outcome:
    start = time.monotonic()
    with tempfile.TemporaryDirectory(prefix=f"mut-{mutation.name}-") as tmp:
        work = Path(tmp)
        repo = make_copy(work)
        try:
            apply(mutation, repo)
        except StaleMutation as exc:
            return Outcome(mutation.name, "STALE", str(exc), time.monotonic() - start)
        rc, output, problem = run_tests(repo, work, mutation.tests, stop_first)
    took = time.monotonic() - start
    if problem:
        return Outcome(mutation.name, "ERROR", problem, took)
    if rc == 0:
        return Outcome(mutation.name, "MISSED", summary_line(output), took)
    if rc in (1, 2, -1):  # tests failed, collection/import errors, or the run hung
        detail = describe_failures(failed_tests(output)) or summary_line(output)
        return Outcome(mutation.name, "caught", detail, took)
    return Outcome(mutation.name, "ERROR", f"pytest exit {rc}: {summary_line(output)}", took)


def baseline(mutations: list[Mutation]) -> Outcome:
    tests = tuple(dict.fromkeys(t for m in mutations for t in m.tests))
    start = time.monotonic()
    with tempfile.TemporaryDirectory(prefix="mut-baseline-") as tmp:
        work = Path(tmp)
        repo = make_copy(work)
        rc, output, problem = run_tests(repo, work, tests, stop_first=False)
    took = time.monotonic() - start
    if problem:
        return Outcome("(baseline)", "ERROR", problem, took)
    if rc != 0:
        return Outcome("(baseline)", "FAILS", describe_failures(failed_tests(output)) or summary_line(output), took)
    return Outcome("(baseline)", "passes", summary_line(output), took)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--list", action="store_true", help="print the planted errors and exit")
    parser.add_argument("--only", action="append", metavar="NAME", help="run only this mutation (repeatable)")
    parser.add_argument("--all-failures", action="store_true",
                        help="run each mutation's tests without -x and name every test that fails")
    parser.add_argument("--no-baseline", action="store_true", help="skip the unmutated run")
    parser.add_argument("--jobs", type=int, default=1, help="mutations checked in parallel (default 1)")
    args = parser.parse_args(argv)

    if args.list:
        width = max(len(m.name) for m in MUTATIONS)
        for m in MUTATIONS:
            print(f"{m.name:<{width}}  {m.description}")
            print(f"{'':<{width}}    in {m.path}; tests: {' '.join(m.tests)}")
        return 0
    selected = list(MUTATIONS)
    if args.only:
        known = {m.name: m for m in MUTATIONS}
        unknown = [n for n in args.only if n not in known]
        if unknown:
            parser.error(f"unknown mutation(s) {', '.join(unknown)} (see --list)")
        selected = [known[n] for n in args.only]

    ok = True
    if not args.no_baseline:
        base = baseline(selected)
        print(f"{base.name}: {base.verdict} ({base.seconds:.0f} s) {base.detail}", flush=True)
        if base.verdict != "passes":
            print("the unmutated tests do not pass: fix that first")
            return 1
    width = max(len(m.name) for m in selected)

    def report(outcome: Outcome) -> Outcome:
        print(f"{outcome.name:<{width}}  {outcome.verdict:<6}  {outcome.seconds:5.0f} s  {outcome.detail}", flush=True)
        return outcome

    with ThreadPoolExecutor(max_workers=max(1, args.jobs)) as pool:
        outcomes = list(pool.map(lambda m: report(check_mutation(m, not args.all_failures)), selected))
    missed = [o.name for o in outcomes if o.verdict != "caught"]
    print(f"\n{len(outcomes) - len(missed)} of {len(outcomes)} planted errors caught"
          + (f"; not caught: {', '.join(missed)}" if missed else ""))
    ok = ok and not missed
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
