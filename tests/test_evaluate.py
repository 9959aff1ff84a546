"""`companion evaluate` end to end on a reduced set, over the real link.

Real plant server subprocesses, real UDP on 127.0.0.1 (free ports), real MAVSDK, the real
`companion.flight.fly`: the paper's constant wind and the breeze hover, plain vs offset-free
MPC, plus a repeat of one flight per case with the same seed. The claims of issue 6 are asserted on the
figures the command writes.
"""

import json
import math
import re

import pytest

from companion import evaluate, plot
from companion.report import CHECK_TOLERANCE

SPEED_FACTOR = evaluate.DEFAULT_SPEED_FACTOR  # the faithful speed of docs/evaluation.md
CASES = "paper-constant,breeze-hover"
CONTROLLERS = "mpc,mpc-offset-free"


@pytest.fixture(scope="module")
def evaluation(tmp_path_factory):
    out = tmp_path_factory.mktemp("evaluation")
    code = evaluate.main(["--case", CASES, "--controller", CONTROLLERS, "--checks", "repeat",
                          "--jobs", "2", "--speed-factor", f"{SPEED_FACTOR:g}",
                          "--out", str(out / "docs"), "--logs", str(out / "logs")])
    data = json.loads((out / "docs" / "results.json").read_text())
    return code, out, data


def test_every_flight_landed_and_was_measured_on_ground_truth(evaluation):
    code, out, data = evaluation
    assert code == 0
    assert len(data["flights"]) == 2 * 2 + 2  # cases x controllers, then a repeat per case
    for f in data["flights"]:
        assert f["outcome"] == "landed", f["run_id"]
        m = f["metrics"]
        assert m["failsafe"] == 0.0 and m["sp_rejected"] == 0.0
        assert 0.0 < m["hold_rms_3d_m"] < 0.5
        assert m["loop_rate_hz"] > 5.0 and m["sp_interval_ms_p50"] > 0.0
    # The paper's wind was applied at the step, by the ground-station link.
    for f in data["flights"]:
        if f["spec"]["case"] == "paper-constant":
            assert f["summary"]["wind_applied_at_s"] is not None


def test_offset_free_mpc_removes_the_steady_offset(evaluation):
    _, _, data = evaluation
    claim = data["offset_free_claim"]
    rows = {r["case"]: r for r in claim["rows"]}
    assert set(rows) == {"paper-constant", "breeze-hover"}
    for case, row in rows.items():
        ss = row["ss_error_3d_m"]
        assert ss["mpc-offset-free"] < 0.01, (case, ss)
        assert ss["mpc"] >= 0.01, (case, ss)
    assert claim["met"]


def test_same_seed_gives_the_same_figures(evaluation):
    _, _, data = evaluation
    checks = data["checks"]
    assert [(c["check"], c["case"], c["controller"]) for c in checks] == [
        ("repeat", "paper-constant", "mpc"), ("repeat", "breeze-hover", "mpc")]
    for check in checks:
        for key, delta in check["delta"].items():
            assert delta is None or delta <= CHECK_TOLERANCE[key], (check["case"], key, delta)


def test_report_tables_and_figures(evaluation):
    _, out, data = evaluation
    md = (out / "docs" / "results.md").read_text()
    assert "### paper-constant" in md and "### breeze-hover" in md
    verdicts = re.findall(r"\| 10–90 % rise time.*\| (\*\*(?:not )?met\*\*) \|", md)
    assert len(verdicts) == 1  # the paper table states it, met or not
    assert f"--speed-factor {SPEED_FACTOR:g}" in md and "## Timing" in md
    for name in ("fig4a-positions.png", "fig4b-inputs.png", "controllers-paper-constant.png",
                 "controllers-breeze-hover.png"):
        assert (out / "docs" / "figures" / name).read_bytes()[:4] == b"\x89PNG"
    paper = data["paper"]["paper-constant"]
    assert all(math.isfinite(r) for r in paper["rise_time_s"][:2])


def test_companion_plot_on_a_real_flight(evaluation, capsys):
    _, out, _ = evaluation
    logs = out / "logs"
    flight = logs / "paper-constant--mpc-offset-free--seed0.flight.csv"
    truth = logs / "paper-constant--mpc-offset-free--seed0.truth.csv"
    png = out / "flight.png"
    assert plot.main([str(flight), "--truth", str(truth), "-o", str(png)]) == 0
    text = capsys.readouterr().out
    assert png.read_bytes()[:4] == b"\x89PNG"
    rows = [ln.split() for ln in text.splitlines() if re.match(r"\s+[ned]\s", ln)]
    assert [r[0] for r in rows] == ["n", "e", "d"]
    assert all(float(r[1]) > 0.0 for r in rows)  # a rise time on every axis of the step
