"""Ctrl-C during a campaign leaves a valid table and no process behind; the same command then
flies only what is missing. The campaign runs as its own process (`python -m companion
campaign`), on the local pool and on a local Ray, interrupted with SIGINT by pid once its first
row is in the table and the next flight is airborne; the rest is then flown on the local pool."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from companion.evaluation.campaign_table import parse_table, read_table
from test_campaign import plant_pids
from test_campaign_grid import short_grid


def _children(pid: int) -> list[int]:
    out = []
    for entry in os.listdir("/proc"):
        if entry.isdigit():
            try:
                stat = Path(f"/proc/{entry}/stat").read_text()
            except OSError:
                continue
            if int(stat.rsplit(")", 1)[1].split()[1]) == pid:
                out.append(int(entry))
    return out


def _descendants(pid: int) -> list[int]:
    out, todo = [], [pid]
    while todo:
        kids = _children(todo.pop())
        out += kids
        todo += kids
    return out


def _alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        return False
    return state != "Z"


@pytest.mark.parametrize("engine", ["local", "ray"])
def test_ctrl_c_leaves_whole_rows_and_the_same_command_resumes(tmp_path, engine):
    grid = short_grid(tmp_path / "grid", seeds=2)
    out = tmp_path / "out"
    table = out / "flights.csv"
    cmd = [sys.executable, "-m", "companion", "campaign", str(grid), "--engine", engine,
           "--jobs", "1", "--out", str(out)]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline and proc.poll() is None:
            if table.exists() and len(table.read_text().splitlines()) >= 2 \
                    and plant_pids(str(out)):               # row 1 in, flight 2 airborne
                break
            time.sleep(0.1)
        assert proc.poll() is None, proc.communicate()
        workers = _descendants(proc.pid)   # workers and plants; with Ray its daemons too
        assert workers
        proc.send_signal(signal.SIGINT)
        _, err = proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == 130, err
    assert "interrupted" in err and "Run the same command" in err
    text = table.read_text()
    header, rows, whole = parse_table(text)
    assert whole == len(text) and len(rows) == 1          # whole rows only: the finished one
    assert rows[0]["status"] == "ok"
    deadline = time.monotonic() + 20
    while time.monotonic() < deadline and (plant_pids(str(out)) or any(map(_alive, workers))):
        time.sleep(0.1)
    assert plant_pids(str(out)) == [] and not any(map(_alive, workers))
    # the same command flies the flight that had not finished, and only that one; Ray's table
    # resumes on the local pool (the table is the engines' common ground; a second Ray start
    # would cost seconds and test nothing more: tests/test_campaign_ray.py flies a whole grid)
    again = subprocess.run([*cmd[:cmd.index("--engine") + 1], "local",
                            *cmd[cmd.index("--engine") + 2:]],
                           capture_output=True, text=True, timeout=180)
    assert again.returncode == 0, again.stderr
    assert "1 already in" in again.stdout and "1 to fly" in again.stdout
    final = read_table(table)
    assert [r["seed"] for r in final][0] == rows[0]["seed"] and len(final) == 2
    assert sorted(r["seed"] for r in final) == ["0", "1"]
    assert all(r["status"] == "ok" for r in final)
