"""Flights that crash are recorded as failed with their logs, and the campaign goes on.

One worker, three seeds of the short hover: the first flight's plant is killed mid-flight
(SIGKILL: the vehicle vanishes, and the flight ends with it), the second flight's worker process is killed (a crash of the
companion's process), the third flies. Processes are found by their command line, which holds
this test's own folder, and killed by pid.
"""

from __future__ import annotations

import os
import signal
import threading
import time
from pathlib import Path

from companion.evaluation import campaign
from companion.evaluation.campaign_table import read_table
from test_campaign import plant_pids
from test_campaign_grid import short_grid


def _ppid(pid: int) -> int:
    stat = Path(f"/proc/{pid}/stat").read_text()
    return int(stat.rsplit(")", 1)[1].split()[1])


class Saboteur(threading.Thread):
    """Kill seed 0's plant and seed 1's worker once each flight is airborne."""

    def __init__(self, logs: Path) -> None:
        super().__init__(daemon=True)
        self.logs = logs
        self.killed: dict[str, int] = {}
        self.stop = threading.Event()

    def _airborne(self, run_id: str) -> bool:
        truth = self.logs / f"{run_id}.truth.csv"
        return truth.exists() and truth.stat().st_size > 200_000   # a few simulated seconds

    def run(self) -> None:
        while not self.stop.is_set() and len(self.killed) < 2:
            for seed, what in ((0, "plant"), (1, "worker")):
                run_id = f"short--default--mpc--seed{seed}"
                if what in self.killed or not self._airborne(run_id):
                    continue
                for pid in plant_pids(f"{run_id}.truth.csv"):
                    target = pid if what == "plant" else _ppid(pid)
                    if what == "worker":
                        cmd = Path(f"/proc/{target}/cmdline").read_bytes()
                        assert b"multiprocessing" in cmd, cmd  # the campaign's worker, no other
                    os.kill(target, signal.SIGKILL)
                    self.killed[what] = target
            time.sleep(0.05)


def test_a_killed_plant_and_a_killed_worker_are_failed_rows_and_the_rest_flies(tmp_path):
    grid = short_grid(tmp_path / "grid", seeds=3, retries=0)   # a retry would hide the kill
    out = tmp_path / "out"
    saboteur = Saboteur(out / "logs")
    saboteur.start()
    try:
        code = campaign.main([str(grid), "--engine", "local", "--jobs", "1", "--out", str(out)])
    finally:
        saboteur.stop.set()
        saboteur.join(timeout=5)
    assert set(saboteur.killed) == {"plant", "worker"}
    assert code == 1                                      # some flights failed
    rows = {int(r["seed"]): r for r in read_table(out / campaign.TABLE_NAME)}
    assert sorted(rows) == [0, 1, 2]
    vanished, crashed, flown = rows[0], rows[1], rows[2]
    assert vanished["status"] == "failed"
    # ended when its plant did, not after the link's reattach timeout
    assert "the plant process ended mid-flight (exit code -9)" in vanished["outcome"]
    assert (out / vanished["truth_log"]).is_file() and (out / vanished["flight_log"]).is_file()
    assert crashed["status"] == "failed"
    assert crashed["outcome"].startswith("error: worker process died"), crashed["outcome"]
    assert flown["status"] == "ok" and flown["outcome"] == "landed"
    assert plant_pids(str(tmp_path)) == []                # every plant ended with its flight
    # --retry-failed flies the two failed flights again and keeps the one that landed
    assert campaign.main([str(grid), "--engine", "local", "--jobs", "2", "--out", str(out),
                          "--retry-failed"]) == 0
    again = {int(r["seed"]): r for r in read_table(out / campaign.TABLE_NAME)}
    assert sorted(again) == [0, 1, 2] and all(r["status"] == "ok" for r in again.values())
    assert again[2] == flown


def test_a_flight_that_raises_is_an_error_with_its_traceback_kept(tmp_path):
    from companion.evaluation.campaign_table import flight_row
    from companion.evaluation.cases import Case, FlightSpec
    from companion.evaluation.evaluate import run_flight

    missing = tmp_path / "missing-profile.toml"
    case = Case("x", "calm", "hover-20", str(missing), False, "custom", "a profile that is not")
    result = run_flight(FlightSpec("x", "mpc", 0, 3.0, case_def=case), tmp_path / "logs",
                        retries=1)
    assert result.outcome.startswith("error: ") and "missing-profile.toml" in result.outcome
    assert result.summary["attempts"] == 2 and len(result.summary["retried"]) == 1
    trace = Path(result.summary["error_log"]).read_text()
    assert trace.count("Traceback") == 2 and "load_tuning" in trace
    row = flight_row("k", result, tmp_path)
    assert row["status"] == "failed" and row["error_log"] == "logs/x--mpc--seed0.error.txt"
