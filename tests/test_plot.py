"""companion plot: the Fig. 4-style PNG and the printed step-response figures."""

import math
import re

import matplotlib.image
import pytest

from companion.evaluation import plot
from companion.evaluation.logs import read_flight_log, read_ground_truth
from test_logs_synthetic import write_flight_log, write_ground_truth

TAU_S = 0.3


def test_plot_flight_writes_a_png(tmp_path):
    log = write_flight_log(tmp_path / "flight.csv", tau_s=TAU_S)
    truth = write_ground_truth(tmp_path / "truth.csv", tau_s=TAU_S)
    out = plot.plot_flight(log, tmp_path / "out" / "fig.png", truth_path=truth)
    assert out == tmp_path / "out" / "fig.png"
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    image = matplotlib.image.imread(out)
    assert image.shape[0] > 600 and image.shape[1] > 1000  # 11 x 7.5 in at 110 dpi


def test_figure_has_the_paper_panels(tmp_path):
    flight = read_flight_log(write_flight_log(tmp_path / "flight.csv"))
    truth = read_ground_truth(write_ground_truth(tmp_path / "truth.csv"))
    fig = plot.flight_figure(flight, truth)
    axes = fig.get_axes()
    assert [ax.get_ylabel() for ax in axes] == [
        label for pair in zip(plot.POSITION_PANELS, plot.INPUT_PANELS) for label in pair]
    north = axes[0]
    labels = [line.get_label() for line in north.get_lines()]
    assert labels == ["position (plant truth)", "companion estimate", "reference"]
    # t = 0 is the mission start; the step to +1 m north is drawn from the log's reference.
    ref_line = north.get_lines()[2]
    x, y = ref_line.get_data()
    assert y.max() == pytest.approx(1.0) and y.min() == pytest.approx(0.0)
    up = axes[4]
    assert up.get_lines()[-1].get_data()[1].max() == pytest.approx(3.0)  # up = -down
    assert "controller mpc" in fig._suptitle.get_text()
    assert "wind paper-constant" in fig._suptitle.get_text()
    # Without truth: one position line and the reference.
    fig2 = plot.flight_figure(flight)
    assert [ln.get_label() for ln in fig2.get_axes()[0].get_lines()] == ["position", "reference"]


def _row(out: str, axis: str) -> list[str]:
    line = next(ln for ln in out.splitlines() if re.match(rf"\s*{axis}\s", ln))
    return line.split()


def test_main_prints_step_figures_per_axis(tmp_path, capsys):
    log = write_flight_log(tmp_path / "flight.csv", tau_s=TAU_S)
    truth = write_ground_truth(tmp_path / "truth.csv", tau_s=TAU_S, bias_ned_m=(0.0, 0.02, 0.0))
    png = tmp_path / "p.png"
    assert plot.main([str(log), "-o", str(png), "--truth", str(truth)]) == 0
    out = capsys.readouterr().out
    assert png.is_file() and f"wrote {png}" in out
    assert "measured on: ground truth" in out
    for axis in "ned":
        rise, overshoot, settle, sse, rms, _ = (float(v) for v in _row(out, axis)[1:])
        b = 0.02 if axis == "e" else 0.0  # truth = b + 1 - exp(-t / tau) on the east axis
        assert rise == pytest.approx(TAU_S * math.log((0.9 + b) / (0.1 + b)), abs=0.01)
        assert overshoot == pytest.approx(b, abs=1e-6)
        assert settle == pytest.approx(TAU_S * math.log(1 / (0.02 + b)), abs=0.02)
        assert sse == pytest.approx(b, abs=1e-4)
        assert rms > 0.0


def test_main_measures_the_companion_log_alone_and_5cm_band(tmp_path, capsys):
    log = write_flight_log(tmp_path / "flight.csv", tau_s=TAU_S)
    assert plot.main([str(log), "--settling-band", "5cm"]) == 0
    out = capsys.readouterr().out
    assert (tmp_path / "flight.png").is_file()
    assert "measured on: flight log" in out and "settle 5cm" in out
    settle = float(_row(out, "n")[3])
    assert settle == pytest.approx(TAU_S * math.log(20), abs=0.06)  # 20 Hz log


def test_main_reports_a_malformed_log(tmp_path, capsys):
    bad = tmp_path / "bad.csv"
    bad.write_text("# nothing\nt_s,phase\n1,mission\n")
    assert plot.main([str(bad)]) == 2
    err = capsys.readouterr().err
    assert "not a flight log: missing column" in err
    assert not (tmp_path / "bad.png").exists()
