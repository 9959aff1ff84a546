"""Synthetic flights written in the plant ground-truth and companion flight-log formats, for tests.

No tests here: imported by test_logs.py and test_plot.py. The flight is a first-order response
(time constant ``tau_s``) to the paper's step: hover at (0, 0, -2) m, then (1, 1, -3) m NED.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from companion.evaluation.logs import FLIGHT_LOG_COLUMNS, GROUND_TRUTH_COLUMNS

T_TAKEOFF_S = 1.0
T_MISSION_S = 4.0
T_STEP_S = 6.0
T_LAND_S = 16.0
T_END_S = 19.0
START_NED_M = np.array([0.0, 0.0, -2.0])
TARGET_NED_M = np.array([1.0, 1.0, -3.0])


def _phase(t: np.ndarray) -> np.ndarray:
    return np.select(
        [t < T_TAKEOFF_S, t < T_MISSION_S, t < T_LAND_S, t < T_END_S - 0.5],
        ["preflight", "takeoff", "mission", "land"], "done")


def _trajectory(t: np.ndarray, tau_s: float, bias_ned_m) -> tuple[np.ndarray, np.ndarray]:
    """Position and reference (n, 3) NED."""
    ref = np.where((t >= T_STEP_S)[:, None], TARGET_NED_M, START_NED_M)
    climb = np.clip((t - T_TAKEOFF_S) / (T_MISSION_S - T_TAKEOFF_S), 0.0, 1.0)
    pos = START_NED_M * climb[:, None]
    resp = 1.0 - np.exp(-np.clip(t - T_STEP_S, 0.0, None) / tau_s)
    pos = pos + resp[:, None] * (TARGET_NED_M - START_NED_M)
    descent = np.clip((t - T_LAND_S) / (T_END_S - 0.5 - T_LAND_S), 0.0, 1.0)
    pos[:, 2] = pos[:, 2] * (1.0 - descent)
    return pos + np.asarray(bias_ned_m, float), ref


def write_csv(path: Path, columns, rows: dict[str, np.ndarray], comments=()) -> Path:
    n = len(next(iter(rows.values())))
    with open(path, "w", encoding="utf-8") as f:
        for c in comments:
            f.write(f"# {c}\n")
        f.write(",".join(columns) + "\n")
        for i in range(n):
            f.write(",".join(_fmt(rows[c][i]) for c in columns) + "\n")
    return path


def _fmt(v) -> str:
    if isinstance(v, (str, np.str_)):
        return str(v)
    if isinstance(v, float) and math.isnan(v):
        return ""
    return repr(float(v))


def write_ground_truth(path: Path, *, tau_s: float = 0.3, rate_hz: float = 250.0,
                       bias_ned_m=(0.0, 0.0, 0.0)) -> Path:
    t = np.arange(0.0, T_END_S, 1.0 / rate_hz)
    pos, _ = _trajectory(t, tau_s, bias_ned_m)
    vel = np.gradient(pos, t, axis=0)
    ph = _phase(t)
    airborne = (ph != "preflight") & (ph != "done")
    zeros = np.zeros(t.size)
    pitch = -np.radians(20.0) * np.exp(-np.clip(t - T_STEP_S, 0, None) / tau_s) * (t >= T_STEP_S)
    sp_rx = np.where(airborne, np.floor(t * 20.0) / 20.0, 0.0)
    rows = {c: zeros for c in GROUND_TRUTH_COLUMNS}
    rows.update({
        "t_s": t,
        "mode": np.where(airborne, "OFFBOARD", "AUTO.LOITER"),
        "armed": airborne.astype(float), "landed": (~airborne).astype(float),
        "pos_n_m": pos[:, 0], "pos_e_m": pos[:, 1], "pos_d_m": pos[:, 2],
        "vel_n_mps": vel[:, 0], "vel_e_mps": vel[:, 1], "vel_d_mps": vel[:, 2],
        "pitch_rad": pitch, "q_w": np.ones(t.size),
        "wind_force_n_n": np.full(t.size, 0.1),
        "sp_pitch_rad": pitch, "sp_thrust_norm": np.full(t.size, 0.5),
        "sp_rx_t_s": sp_rx, "sp_rx_count": np.cumsum(np.diff(sp_rx, prepend=0.0) > 0),
    })
    return write_csv(path, GROUND_TRUTH_COLUMNS, rows,
                     ["sitl-plant ground truth", "scenario: paper-constant", "seed: 0"])


def write_flight_log(path: Path, *, tau_s: float = 0.3, bias_ned_m=(0.0, 0.0, 0.0),
                     truncate_last_row: bool = False) -> Path:
    t = np.arange(0.0, T_END_S, 0.05)
    pos, ref = _trajectory(t, tau_s, bias_ned_m)
    vel = np.gradient(pos, t, axis=0)
    ph = _phase(t)
    n = t.size
    zeros = np.zeros(n)
    pitch = -np.radians(20.0) * np.exp(-np.clip(t - T_STEP_S, 0, None) / tau_s) * (t >= T_STEP_S)
    rows = {c: zeros for c in FLIGHT_LOG_COLUMNS}
    rows.update({
        "t_s": t + 100.0, "vehicle_time_s": t, "phase": ph,
        "mode": np.where((ph == "preflight") | (ph == "done"), "AUTO.LOITER", "OFFBOARD"),
        "pos_n_m": pos[:, 0], "pos_e_m": pos[:, 1], "pos_d_m": pos[:, 2],
        "vel_n_mps": vel[:, 0], "vel_e_mps": vel[:, 1], "vel_d_mps": vel[:, 2],
        "ref_n_m": ref[:, 0], "ref_e_m": ref[:, 1], "ref_d_m": ref[:, 2],
        "u_pitch_rad": pitch, "u_roll_rad": -0.5 * pitch, "u_dc_n": 0.3 * pitch,
        "sp_pitch_deg": np.degrees(pitch), "sp_thrust_norm": np.full(n, 0.5),
        "solve_ms": np.full(n, 1.5), "iterations": np.full(n, 10.0),
        "status": np.full(n, "optimal"),
        "dist_n_mps2": np.full(n, float("nan")), "dist_e_mps2": np.full(n, float("nan")),
        "dist_d_mps2": np.full(n, float("nan")),
        "state_age_ms": np.full(n, 4.0),
        "waypoint_index": np.where(ph == "mission", (t >= T_STEP_S).astype(float), float("nan")),
    })
    write_csv(path, FLIGHT_LOG_COLUMNS, rows,
              ["companion flight log", "controller: mpc", "units: SI, NED"])
    if truncate_last_row:
        text = path.read_text()
        path.write_text(text[: text.rstrip("\n").rfind(",")])
    return path
