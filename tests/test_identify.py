"""`companion identify`: the fit (closed-form checks), the vehicle file, and flights over real
UDP against the plant server with its attitude loop made 2x slower and 2x faster.

The plant's true step response comes from the plant itself, independently of the companion:
`sitl_plant.replay` flies PX4's recorded probe setpoints through a plant session with the same
parameters, on simulated time (the companion code never imports sitl_plant; only this test
does).
"""

from __future__ import annotations

import asyncio
import functools
import math
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from companion.control.identification import (IdentificationError, Window, apply_vehicle_model,
                                              check_fit, fit_fopdt, fit_velocity_model,
                                              fopdt_response, fopdt_step, hover_thrust,
                                              load_vehicle_model, vehicle_model_from_fits,
                                              vehicle_toml)
from companion.control.tuning import load_tuning
from companion.flight.identify import (IdentifyOptions, IdentifyRecord, analyse,
                                       excitation_schedule)

G = 9.80665
SPEED = 3.0
"""Plant speed factor of the flights (the companion flies on the vehicle clock)."""


def both_axes(**params: float) -> list[str]:
    """``MC_AX_P=2`` -> the roll and pitch parameters, as ``--param`` assignments."""
    return [f"{name.replace('AX', axis)}={value:g}" for name, value in params.items()
            for axis in ("ROLL", "PITCH")]


PLANTS = {
    "default": [],
    # attitude P halved and the whole rate PID (MC_*RATE_K scales P, I and D) halved
    "slower": both_axes(MC_AX_P=2.0, MC_AXRATE_K=0.5),
    # attitude P x 2.25 and the rate PID x 2.5: about twice as fast, overshoot < 3 %
    "faster": both_axes(MC_AX_P=9.0, MC_AXRATE_K=2.5),
}


# --- synthetic data ---------------------------------------------------------------------------

def integrate_fopdt(t_out, t_sp, u_sp, delay, tau, gain=1.0, offset=0.0, dt=1e-4):
    """tau y' = gain u(t - L) - y by forward Euler on a fine grid (independent of the closed
    form), sampled at t_out."""
    grid = np.arange(t_sp[0], t_out[-1] + dt, dt)
    idx = np.clip(np.searchsorted(t_sp, grid - delay, side="right") - 1, 0, len(u_sp) - 1)
    u = u_sp[idx]
    y = np.empty_like(grid)
    y[0] = gain * u_sp[0]
    a = dt / tau
    for i in range(1, grid.size):
        y[i] = y[i - 1] + a * (gain * u[i - 1] - y[i - 1])
    return offset + np.interp(t_out, grid, y)


def doublet_setpoints(amplitude=6.0, hold=0.7, t0=2.0, rate_hz=20.0, end=6.0):
    t = np.arange(0.0, end, 1.0 / rate_hz)
    u = np.zeros_like(t)
    u[(t >= t0) & (t < t0 + hold)] = amplitude
    u[(t >= t0 + hold) & (t < t0 + 2 * hold)] = -amplitude
    return t, u


@pytest.mark.parametrize("delay,tau", [(0.1, 0.15), (0.15, 0.37), (0.06, 0.054)])
def test_the_closed_form_response_is_the_integrated_one(delay, tau):
    t_sp, u_sp = doublet_setpoints()
    t = np.linspace(1.0, 5.5, 400)
    np.testing.assert_allclose(fopdt_response(t, t_sp, u_sp, delay, tau),
                               integrate_fopdt(t, t_sp, u_sp, delay, tau), atol=6 * 0.02)
    np.testing.assert_allclose(fopdt_step(np.array([delay + tau]), delay, tau), 1 - math.exp(-1))


@pytest.mark.parametrize("noise_deg", [0.0, 0.15])
@pytest.mark.parametrize("delay,tau", [(0.1, 0.15), (0.15, 0.37), (0.06, 0.054)])
def test_a_synthetic_fopdt_response_is_recovered_within_2_percent(delay, tau, noise_deg):
    rng = np.random.default_rng(7)
    windows = []
    t_sp = np.arange(0.0, 14.0, 0.05)                      # 20 Hz; two doublets, opposite signs
    u_sp = np.zeros_like(t_sp)
    for k, start in enumerate((2.0, 8.0)):
        s = (-1) ** k * 6.0
        u_sp[(t_sp >= start) & (t_sp < start + 0.7)] = s
        u_sp[(t_sp >= start + 0.7) & (t_sp < start + 1.4)] = -s
    t_sp = t_sp + rng.uniform(0.0, 0.002, t_sp.size)      # send jitter
    for start in (2.0, 8.0):
        t = np.arange(start - 0.3, start + 2.2, 0.01) + rng.uniform(0, 0.001)
        y = integrate_fopdt(t, t_sp, u_sp, delay, tau, gain=0.98, offset=0.4)
        windows.append(Window(t, y + rng.normal(0.0, noise_deg, t.size)))
    fit = fit_fopdt(windows, t_sp, u_sp)
    assert fit.delay_s == pytest.approx(delay, rel=0.02)
    assert fit.time_constant_s == pytest.approx(tau, rel=0.02)
    assert fit.gain == pytest.approx(0.98, rel=0.02)
    assert np.allclose(fit.offsets, 0.4, atol=0.05)
    assert fit.r2 > 0.99
    check_fit("roll", fit)


def test_a_bad_fit_is_refused_naming_the_axis():
    rng = np.random.default_rng(3)
    t_sp, u_sp = doublet_setpoints()
    t = np.arange(1.7, 4.5, 0.01)
    noise = Window(t, rng.normal(0.0, 3.0, t.size))          # no response to the setpoint at all
    fit = fit_fopdt([noise], t_sp, u_sp)
    assert fit.r2 < 0.8
    with pytest.raises(IdentificationError, match=r"pitch: fit quality R² .* below 0.8"):
        check_fit("pitch", fit)
    with pytest.raises(IdentificationError, match="pitch"):
        vehicle_model_from_fits({"roll": fit_fopdt([Window(t, integrate_fopdt(
            t, t_sp, u_sp, 0.1, 0.15))], t_sp, u_sp), "pitch": fit})
    # a response too small for the setpoint (gain 0.3) is refused too
    weak = fit_fopdt([Window(t, integrate_fopdt(t, t_sp, u_sp, 0.1, 0.15, gain=0.3))],
                     t_sp, u_sp)
    with pytest.raises(IdentificationError, match="roll: gain"):
        check_fit("roll", weak)


def test_drag_and_hover_thrust_from_synthetic_flights():
    dt, k = 1e-4, 0.8
    t = np.arange(0.0, 2.1, dt)
    roll = np.radians(integrate_fopdt(t, *doublet_setpoints(t0=0.2, end=2.1), 0.1, 0.15))
    v = np.zeros_like(t)
    for i in range(1, t.size):   # v' = g tan(roll) - k v, finely
        v[i] = v[i - 1] + dt * (G * math.tan(roll[i - 1]) - k * v[i - 1])
    s = slice(None, None, 200)   # sampled at 50 Hz
    fit = fit_velocity_model([(t[s], G * np.tan(roll[s]), v[s])])
    assert fit.k_per_s == pytest.approx(k, rel=0.05) and fit.gain == pytest.approx(1, rel=0.05)
    assert fit.r2 > 0.99
    assert hover_thrust([0.48, 0.49, 0.50, 0.9], [0.0, 0.01, -0.02, 1.0]) == pytest.approx(0.49)


@pytest.mark.parametrize("delay", [0.0, 0.13, 0.31])
def test_the_thrust_delay_is_found_between_samples(delay):
    """Thrust doublets at 20 Hz, the vertical speed (v' = 15 (u(t - L) - 0.5) - 0.4 v, fine
    Euler) sampled at 50 Hz: the delay comes back to within the fine step, not the sample's."""
    from companion.control.identification import fit_delayed_velocity_model
    t_sp, u = doublet_setpoints(amplitude=0.08, hold=0.5, t0=1.0, end=3.5)
    u = u + 0.5
    dt = 1e-4
    grid = np.arange(0.0, 3.5, dt)
    acting = u[np.clip(np.searchsorted(t_sp, grid - delay, side="right") - 1, 0, u.size - 1)]
    v = np.zeros_like(grid)
    for i in range(1, grid.size):
        v[i] = v[i - 1] + dt * (15.0 * (acting[i - 1] - 0.5) - 0.4 * v[i - 1])
    t = np.arange(0.8, 3.4, 0.02)
    found, fit = fit_delayed_velocity_model(t_sp, u, [(t, np.interp(t, grid, v))])
    assert found == pytest.approx(delay, abs=0.003)
    assert fit.gain == pytest.approx(15.0, rel=0.02) and fit.k_per_s == pytest.approx(0.4, abs=0.05)


# --- the vehicle file -------------------------------------------------------------------------

def good_fits():
    t_sp, u_sp = doublet_setpoints()
    t = np.arange(1.7, 4.5, 0.01)
    f = fit_fopdt([Window(t, integrate_fopdt(t, t_sp, u_sp, 0.12, 0.2))], t_sp, u_sp)
    return {"roll": f, "pitch": f}


def test_the_vehicle_file_round_trips_and_sets_the_tuning(tmp_path):
    model = vehicle_model_from_fits(good_fits(), {"hover_thrust_norm": 0.49,
                                                  "drag_per_s": math.nan}, thrust_latency_s=0.23)
    path = tmp_path / "v.toml"
    path.write_text(vehicle_toml(model, ["test"]))
    loaded = load_vehicle_model(path)
    assert loaded.latency_s == pytest.approx(0.12, rel=0.01)
    assert loaded.attitude_time_constant_s == pytest.approx(0.2, rel=0.01)
    assert loaded.identified["hover_thrust_norm"] == 0.49 and "drag_per_s" not in loaded.identified
    assert loaded.thrust_latency_s == 0.23
    tuning = apply_vehicle_model(load_tuning("default"), loaded)
    assert (tuning.latency_s, tuning.attitude_time_constant_s) == (loaded.latency_s,
                                                                    loaded.attitude_time_constant_s)
    assert tuning.thrust_latency_s == 0.23
    # a file without the thrust's delay (not identified, or written before it was) leaves the
    # tuning's as it is
    older = tmp_path / "older.toml"
    older.write_text(vehicle_toml(vehicle_model_from_fits(good_fits()), ["test"]))
    assert "# thrust_latency_s: not identified" in older.read_text()
    assert load_vehicle_model(older).thrust_latency_s is None
    assert apply_vehicle_model(load_tuning("default"), load_vehicle_model(older)) \
        .thrust_latency_s == load_tuning("default").thrust_latency_s

    # `fly --vehicle` (and demo, which shares the arguments) applies it over the tuning
    import argparse
    from companion.cli import add_flight_arguments, build_options
    p = argparse.ArgumentParser()
    add_flight_arguments(p)
    options = build_options(p.parse_args(["--mission", "hover", "--vehicle", str(path)]),
                            "udpin://127.0.0.1:14540", None)
    assert options.tuning.latency_s == loaded.latency_s
    assert options.tuning.attitude_time_constant_s == loaded.attitude_time_constant_s


BAD_FILES = [
    ("[model]\nlatency_s = 0.1\n", "model.attitude_time_constant_s: missing"),
    ("[model]\nlatency_s = 0.1\nattitude_time_constant_s = nan\n",
     "model.attitude_time_constant_s: must be finite"),
    ("[model]\nlatency_s = -0.05\nattitude_time_constant_s = 0.15\n",
     "model.latency_s: must be >= 0"),
    ("[model]\nlatency_s = 0.1\nattitude_time_constant_s = -inf\n",
     "model.attitude_time_constant_s: must be finite"),
    ("[model]\nlatency_s = 0.1\nattitude_time_constant_s = '0.15'\n",
     "model.attitude_time_constant_s: expected a number"),
    ("[identified]\nroll_r2 = 0.9\n", "model: missing [model] table"),
    ("[model]\nlatency_s = 0.1\nattitude_time_constant_s = 0.15\nthrust_latency_s = -0.1\n",
     "model.thrust_latency_s: must be >= 0"),
]


def test_a_bad_vehicle_file_is_refused_by_fly_naming_the_field(tmp_path, capsys):
    from companion.cli import main
    url = f"udpin://127.0.0.1:{_free_port()}"   # nothing listens: refused before connecting
    for i, (body, message) in enumerate(BAD_FILES):
        path = tmp_path / f"bad{i}.toml"
        path.write_text(body)
        with pytest.raises(IdentificationError, match=message.replace("[", r"\[")):
            load_vehicle_model(path)
        assert main(["fly", "--connect", url, "--vehicle", str(path), "--log",
                     str(tmp_path / "f.csv"), "--quiet"]) == 2
        err = capsys.readouterr().err
        assert message in err and f"bad{i}.toml" in err, err
    assert not (tmp_path / "f.csv").exists()
    proc = subprocess.run([sys.executable, "-m", "companion", "demo", "--vehicle",
                           str(tmp_path / "bad2.toml"), "--out", str(tmp_path / "demo")],
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2 and "model.latency_s: must be >= 0" in proc.stderr, proc.stderr


def test_an_existing_vehicle_file_is_not_overwritten_without_force(tmp_path):
    from companion.cli import main
    path = tmp_path / "vehicle.toml"
    path.write_text("keep me\n")
    # refused before anything connects (nothing listens on this URL)
    assert main(["identify", "--connect", f"udpin://127.0.0.1:{_free_port()}",
                 "--out", str(path), "--quiet"]) == 2
    assert path.read_text() == "keep me\n"
    # a doublet that would drift too far is refused before flying
    assert main(["identify", "--out", str(tmp_path / "new.toml"), "--amplitude-deg", "12",
                 "--step-s", "1.2", "--quiet"]) == 2
    assert not (tmp_path / "new.toml").exists()


# --- the analysis of a record -----------------------------------------------------------------

def synthetic_record(delay=0.1, tau=0.15, drag=1.0, noise_deg=0.1, seed=1,
                     thrust_delay=0.07) -> IdentifyRecord:
    """A record as an identification flight makes it: the schedule's setpoints at 20 Hz, the
    FOPDT attitude at 100 Hz, horizontal velocities from the tilt with linear drag and the
    vertical one from the thrust ``thrust_delay`` s after it was sent, at 50 Hz."""
    rng = np.random.default_rng(seed)
    o = IdentifyOptions(connect_url="udpin://127.0.0.1:14540", repeats=1)
    schedule = excitation_schedule(o)
    t0, hover = 100.0, 0.49
    t_sp = t0 + np.arange(0.0, schedule[-1].end_s, 0.05)
    rows = np.zeros((t_sp.size, 6))
    rows[:, 0] = t_sp
    rows[:, 4] = hover + rng.normal(0.0, 0.003, t_sp.size)
    rows[:, 5] = -1
    for seg in schedule:
        if seg.kind == "hold":
            continue
        w = (t_sp - t0 >= seg.start_s) & (t_sp - t0 < seg.end_s)
        values = np.array([seg.value_at(t) for t in t_sp[w] - t0])
        col = {"roll": 1, "pitch": 2, "thrust": 4}[seg.kind]
        rows[w, col] = values + (hover if seg.kind == "thrust" else 0.0)
        rows[w, 5] = seg.index
    rec = IdentifyRecord(mpc_thr_hover=0.5)
    rec.setpoints = [tuple(r) for r in rows]
    rec.segments = [(s.index, s.kind, t0 + s.start_s, t0 + s.end_s) for s in schedule]
    t_att = t0 + np.arange(0.0, schedule[-1].end_s, 0.01)
    roll = integrate_fopdt(t_att, t_sp, rows[:, 1], delay, tau, dt=5e-4)
    pitch = integrate_fopdt(t_att, t_sp, rows[:, 2], delay, tau, dt=5e-4)
    rec.attitude = [(t, r + rng.normal(0, noise_deg), p + rng.normal(0, noise_deg), 0.0)
                    for t, r, p in zip(t_att, roll, pitch)]
    dt = 0.01
    ve = np.zeros(t_att.size)
    vn = np.zeros(t_att.size)
    for i in range(1, t_att.size):
        ve[i] = ve[i - 1] + dt * (G * math.tan(math.radians(roll[i - 1])) - drag * ve[i - 1])
        vn[i] = vn[i - 1] + dt * (-G * math.tan(math.radians(pitch[i - 1])) - drag * vn[i - 1])
    thrust = rows[np.clip(np.searchsorted(t_sp, t_att - thrust_delay, side="right") - 1, 0,
                          t_sp.size - 1), 4]
    vu = np.zeros(t_att.size)
    for i in range(1, t_att.size):   # v_up' = 20 m/s² per unit thrust off hover - 0.3 v_up
        vu[i] = vu[i - 1] + dt * (20.0 * (thrust[i - 1] - hover) - 0.3 * vu[i - 1])
    rec.position = [(t, 0.0, 0.0, -2.5, n, e, -u) for t, n, e, u in
                    zip(t_att[::2], vn[::2], ve[::2], vu[::2])]
    return rec


def test_a_record_is_fitted_and_a_bad_one_writes_nothing(tmp_path):
    from companion.cli import main
    ident = analyse(synthetic_record())
    for axis in ("roll", "pitch"):
        fit = ident.axes[axis].fit
        assert fit.delay_s == pytest.approx(0.1, rel=0.03), axis
        assert fit.time_constant_s == pytest.approx(0.15, rel=0.03), axis
    assert ident.hover_thrust_norm == pytest.approx(0.49, abs=0.002)
    assert ident.drag is not None and ident.drag.k_per_s == pytest.approx(1.0, rel=0.1)
    assert ident.thrust_latency_s == pytest.approx(0.07, abs=0.011)
    assert ident.hover_from_steps == pytest.approx(0.49, abs=0.005)

    good = tmp_path / "good.csv"
    synthetic_record().write_csv(good)
    out = tmp_path / "v.toml"
    assert main(["identify", "--from-record", str(good), "--out", str(out), "--quiet"]) == 0
    written = load_vehicle_model(out)
    assert written.attitude_time_constant_s == pytest.approx(0.15, rel=0.03)
    assert written.thrust_latency_s == pytest.approx(0.07, abs=0.011)
    assert out.with_suffix(".png").stat().st_size > 10_000

    bad = tmp_path / "bad.csv"
    synthetic_record(noise_deg=8.0).write_csv(bad)          # drowned in noise: R² far below 0.8
    out2 = tmp_path / "v2.toml"
    assert main(["identify", "--from-record", str(bad), "--out", str(out2), "--quiet"]) == 2
    assert not out2.exists() and not out2.with_suffix(".png").exists()

    unsafe = synthetic_record()
    unsafe.unsafe = "envelope: left the 2 m box"
    unsafe.write_csv(bad)
    assert main(["identify", "--from-record", str(bad), "--out", str(out2), "--quiet"]) == 2
    assert not out2.exists()


# --- the plant's true step response -----------------------------------------------------------

@functools.lru_cache(maxsize=None)
def _replay(params: tuple[str, ...]):
    from sitl_plant.replay import replay
    from sitl_plant.step_response import reference_record
    return replay(reference_record(10), params=tuple(tuple(p.split("=", 1)) for p in params))


def plant_steps(params: list[str]):
    """The plant's response to PX4's recorded 10° probe steps (sitl_plant.replay): the record
    and its first roll and first pitch step (each from rest)."""
    from sitl_plant.step_response import probe_steps
    record = _replay(tuple(params))
    steps = probe_steps(record)
    return record, [s for s in steps if s.start_deg == 0.0 and s.target_deg > 0.0]


def true_step(params: list[str]) -> tuple[float, list[tuple[np.ndarray, np.ndarray]]]:
    """The plant's t63 (s, interpolated between ATTITUDE samples; mean of roll and pitch) and
    its normalised step traces (t since the step, fraction of the step)."""
    from sitl_plant.step_response import hold_of, probe_steps
    record, steps = plant_steps(params)
    hold = hold_of(probe_steps(record))
    t63s, traces = [], []
    for s in steps:
        a = record.attitude
        w = (a[:, 0] >= s.t_s) & (a[:, 0] < s.t_s + hold)
        t = a[w, 0] - s.t_s
        y = (a[w, 1 + s.axis] - s.start_deg) / (s.target_deg - s.start_deg)
        i = int(np.argmax(y >= 1 - math.exp(-1)))
        t63s.append(t[i - 1] + (1 - math.exp(-1) - y[i - 1]) * (t[i] - t[i - 1]) / (y[i] - y[i - 1]))
        traces.append((t, y))
    return float(np.mean(t63s)), traces


def test_the_chosen_params_make_the_attitude_loop_2x_slower_and_2x_faster():
    from sitl_plant.step_response import figures_of
    t63 = {}
    for name, params in PLANTS.items():
        record, _ = plant_steps(params)
        figures = figures_of(record)
        t63[name] = float(np.median([figures[0].t63_ms, figures[3].t63_ms]))  # from rest
        assert max(f.overshoot_pct for f in figures) < 5.0, name
    print(f"\nplant t63 (figures_of, ms): {t63}")
    assert 1.8 < t63["slower"] / t63["default"] < 2.2
    assert 0.42 < t63["faster"] / t63["default"] < 0.58


# --- flights over UDP against the plant server ------------------------------------------------

def _free_port() -> int:
    from companion.link.plant_process import free_udp_port
    return free_udp_port()


async def _identify(plant_args: list[str], out: Path, *extra: str) -> tuple[int, str, str, Path]:
    from companion.link.plant_process import PlantProcess
    log = out.with_name(out.stem + "-plant.csv")
    args = [a for p in plant_args for a in ("--param", p)] + ["--log-rate-hz", "50"]
    async with PlantProcess(speed_factor=SPEED, extra_args=args, log_path=log) as plant:
        proc = await asyncio.create_subprocess_exec(
            sys.executable, "-m", "companion", "identify", "--connect", plant.connect_url,
            "--out", str(out), "--quiet", *extra,
            stdout=asyncio.subprocess.PIPE, stderr=asyncio.subprocess.PIPE)
        stdout, stderr = await asyncio.wait_for(proc.communicate(), 120.0)
        await asyncio.sleep(0.2)
    return proc.returncode, stdout.decode(), stderr.decode(), log


@pytest.mark.parametrize("plant", ["default", "slower", "faster"])
def test_identify_flies_and_finds_the_plants_attitude_loop(plant, tmp_path):
    from conftest import read_truth
    truth_t63, traces = true_step(PLANTS[plant])
    out = tmp_path / f"{plant}.toml"
    t0 = time.monotonic()
    # the default plant with the command's defaults; on the others one doublet per axis, no
    # thrust doublet (nothing here checks its fit), at 1.5 m (a shorter climb and descent)
    extra = () if plant == "default" else ("--repeats", "1", "--thrust-step", "0",
                                           "--altitude", "1.5")
    rc, stdout, stderr, log = asyncio.run(_identify(PLANTS[plant], out, *extra))
    wall = time.monotonic() - t0
    print(f"\n{plant}: {wall:.1f} s wall\n{stdout}")
    assert rc == 0, stdout + stderr
    assert "outcome: landed" in stdout
    model = load_vehicle_model(out)
    info = model.identified
    for axis, (t, y) in zip(("roll", "pitch"), traces):
        delay, tau = info[f"{axis}_latency_s"], info[f"{axis}_time_constant_s"]
        assert info[f"{axis}_r2"] > 0.95
        assert delay + tau == pytest.approx(truth_t63, rel=0.10), (axis, delay, tau, truth_t63)
        rms = float(np.sqrt(np.mean((fopdt_step(t, delay, tau) - y) ** 2)))
        assert rms < 0.06, (axis, rms)            # the whole curve, not just one point
    assert model.latency_s + model.attitude_time_constant_s == pytest.approx(truth_t63, rel=0.1)
    assert info["hover_thrust_norm"] == pytest.approx(0.49, abs=0.01)   # SIH quadx: 0.49
    if plant == "default":
        # a first-order motor lag of tau (SIH_T_TAU 0.05 s) is, in the velocity it integrates
        # to, a pure delay of tau (0.050 s on a quiet machine); the link and the companion's
        # own sending add to it, and to the attitude's delay, which has the attitude loop too
        assert 0.04 <= model.thrust_latency_s < model.latency_s, (model.thrust_latency_s,
                                                                   model.latency_s)
    assert info.get("drag_per_s", 1.0) == pytest.approx(1.0, rel=0.15)  # SIH_KDV / mass
    assert out.with_suffix(".png").stat().st_size > 10_000
    truth = read_truth(log)
    assert truth["armed"].max() == 1 and truth["armed"][-1] == 0      # flew, landed, disarmed
    # the vehicle file flies: `fly --vehicle` puts it in the tuning
    tuning = apply_vehicle_model(load_tuning("default"), model)
    assert tuning.attitude_time_constant_s == model.attitude_time_constant_s


def test_an_unsafe_excitation_aborts_lands_and_writes_nothing(tmp_path):
    from conftest import read_truth
    out = tmp_path / "unsafe.toml"
    rc, stdout, stderr, log = asyncio.run(_identify([], out, "--envelope-m", "0.2",
                                                    "--altitude", "1.5"))
    assert rc == 2, stdout + stderr
    assert "unsafe excitation" in stderr and "envelope: left the 0.2 m box" in stderr
    assert not out.exists() and not out.with_suffix(".png").exists()
    truth = read_truth(log)
    assert truth["armed"].max() == 1 and truth["armed"][-1] == 0      # held, landed, disarmed
    assert "AUTO.LAND" in set(truth["mode"])
