"""The robustness benchmark's pieces that need no flight (the flights are the benchmark)."""

from __future__ import annotations

from companion.evaluation.robustness import main, plant_args, table


def test_plant_args_scale_both_loops_and_add_the_delay():
    args = plant_args(2.0, 50.0)
    assert args == ["--param", "MC_ROLL_P=2", "--param", "MC_PITCH_P=2",
                    "--param", "MC_ROLLRATE_K=0.5", "--param", "MC_PITCHRATE_K=0.5",
                    "--latency-ms", "50"]


def test_table_names_a_refused_identification_and_the_default_flight():
    hold = {"outcome": "landed", "hold_p2p_m": [0.01, 0.02, 0.0], "at_bound": 0.25,
            "max_tilt_sp_deg": 30.0}
    text = table([{"slowdown": 4.0, "delay_ms": 100.0, "identify_error": "refused: unsafe",
                   "with_default": hold}])
    row = text.splitlines()[-1]
    assert row.startswith("| ×4 | 100 ms | refused: refused: unsafe | – | – | – |")
    assert row.endswith("| landed | 1.0 / 2.0 / 0.0 | 25 % (max 30°) |")


def test_bad_arguments_are_refused_before_anything_flies(capsys):
    assert main(["--slowdown", "fast"]) == 2
    assert main(["--slowdown", "100"]) == 2
    assert "slowdown" in capsys.readouterr().err
