"""`companion evaluate` end to end on a reduced set, over the real link.

Real plant server subprocesses, real UDP on 127.0.0.1 (free ports), real MAVSDK, the real
`companion.flight.runner.fly`: the paper's constant wind, plain vs offset-free MPC, plus a repeat of the
offset-free flight with the same seed. The claims of issue 6 are asserted on the figures the
command writes (the breeze and Dryden claims need the longer hovers: the default set).
"""

import json
import math
import re

import pytest

from companion.evaluation import evaluate, plot
from companion.evaluation.report import CHECK_TOLERANCE

CASES = "paper-constant"
CONTROLLERS = "mpc,mpc-offset-free"


@pytest.fixture(scope="module")
def evaluation(tmp_path_factory):
    out = tmp_path_factory.mktemp("evaluation")
    # In lockstep (the default): two flights at once on two cores change nothing in them.
    code = evaluate.main(["--case", CASES, "--controller", CONTROLLERS, "--checks", "repeat",
                          "--jobs", "2", "--out", str(out / "docs"), "--logs", str(out / "logs")])
    data = json.loads((out / "docs" / "results.json").read_text())
    return code, out, data


def test_every_flight_landed_and_was_measured_on_ground_truth(evaluation):
    code, out, data = evaluation
    assert code == 0
    assert len(data["flights"]) == 2 + 1  # both controllers, then the repeat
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
    (row,) = claim["rows"]
    assert row["case"] == "paper-constant"
    ss = row["ss_error_3d_m"]
    # 0.1 N on 1 kg: plain MPC settles where its LQR gain balances the force (about 10 mm).
    assert 0.008 < row["expected_plain_offset_m"] < 0.012
    assert ss["mpc-offset-free"] < 0.01, ss
    assert ss["mpc"] >= 0.005, ss
    assert claim["met"]


def test_same_seed_gives_the_same_steady_state_error(evaluation):
    _, _, data = evaluation
    (check,) = data["checks"]
    assert (check["check"], check["case"], check["controller"]) == (
        "repeat", "paper-constant", "mpc-offset-free")
    # In lockstep the same seed is the same flight: every figure of the check is equal
    assert check["delta"]["ss_error_3d_m"] <= CHECK_TOLERANCE["ss_error_3d_m"], check["delta"]
    assert all(v in (0.0, None) for v in check["delta"].values()), check["delta"]
    assert sum(v == 0.0 for v in check["delta"].values()) > 5    # None: a figure undefined in both


def test_report_tables_and_figures(evaluation):
    _, out, data = evaluation
    md = (out / "docs" / "results.md").read_text()
    assert "### paper-constant" in md
    verdicts = re.findall(r"\| 10–90 % rise time.*\| (\*\*(?:not )?met\*\*) \|", md)
    assert len(verdicts) == 1  # the paper table states it, met or not
    assert "in lockstep (as fast as the CPU allows" in md and "## Timing" in md
    assert f"--controller {CONTROLLERS} --seed 0 --speed-factor 0`" in md
    for name in ("fig4a-positions.png", "fig4b-inputs.png", "controllers-paper-constant.png"):
        assert (out / "docs" / "figures" / name).read_bytes()[:4] == b"\x89PNG"
    paper = data["paper"]["paper-constant"]
    assert all(math.isfinite(r) for r in paper["rise_time_s"][:2])


def test_companion_plot_on_a_real_flight(evaluation, capsys):
    _, out, data = evaluation
    logs = out / "logs"
    run_id = "paper-constant--mpc-offset-free--seed0"
    png = out / "flight.png"
    assert plot.main([str(logs / f"{run_id}.flight.csv"), "--truth",
                      str(logs / f"{run_id}.truth.csv"), "-o", str(png)]) == 0
    text = capsys.readouterr().out
    assert png.read_bytes()[:4] == b"\x89PNG"
    rows = {ln.split()[0]: ln.split() for ln in text.splitlines() if re.match(r"\s+[ned]\s", ln)}
    assert list(rows) == ["n", "e", "d"]
    # What `companion plot` prints is what the evaluation measured on the same logs.
    (flight,) = [f for f in data["flights"] if f["run_id"] == run_id]
    for axis, row in rows.items():
        for printed, key in ((row[1], "rise_time_s"), (row[4], "ss_error_m"), (row[5], "rms_m")):
            measured = flight["metrics"][f"{key}.{axis}"]
            if measured is None:
                assert printed == "—"
            else:
                assert float(printed) == pytest.approx(measured, abs=0.006)
