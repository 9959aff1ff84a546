"""What the command line prints and returns: --json keeps stdout JSON only, bad options rc 2."""

from __future__ import annotations

import json
import subprocess
import sys


def test_demo_json_prints_only_json_on_stdout(tmp_path):
    out = subprocess.run([sys.executable, "-m", "companion", "demo", "--json", "--speed-factor",
                          "5", "--out", str(tmp_path)], capture_output=True, text=True,
                         timeout=180)
    assert out.returncode == 0, out.stderr[-2000:]
    lines = [line for line in out.stdout.splitlines() if line.strip()]
    parsed = [json.loads(line) for line in lines]  # every line is JSON
    summary = parsed[-1]["summary"]
    assert summary["outcome"] == "landed"
    assert summary["plot"].endswith("flight.png") and summary["summary_file"].endswith(".json")
    assert "plant: scenario" in out.stderr  # the human-readable lines went to stderr


def test_demo_with_an_unknown_scenario_is_a_usage_error(tmp_path):
    out = subprocess.run([sys.executable, "-m", "companion", "demo", "--scenario", "nope",
                          "--out", str(tmp_path)], capture_output=True, text=True, timeout=120)
    assert out.returncode == 2
    assert "scenario 'nope'" in out.stderr and "Traceback" not in out.stderr
