"""The ground-truth CSV log: true state, wind, tracked setpoint, mode, per physics step.

A plain CSV (PlotJuggler, pandas and spreadsheets read it without options): one header row,
then one row per physics step (or every k-th with ``log_rate_hz``); the columns are listed in
docs/plant-server.md#ground-truth-log. The metadata (``key: value`` lines: format, scenario,
wind_scale, seed, ..., units) goes to the sidecar ``<log>.meta.txt`` (:func:`meta_path`). The
writer only formats and writes; the server decides when to flush (at least once a second) and
closes both.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Iterable, TextIO

from sitl_plant.rotation import euler_from_quat

COLUMNS = (
    "t_s", "mode", "armed", "landed", "failsafe",
    "pos_n_m", "pos_e_m", "pos_d_m", "vel_n_mps", "vel_e_mps", "vel_d_mps",
    "roll_rad", "pitch_rad", "yaw_rad", "q_w", "q_x", "q_y", "q_z",
    "rate_x_radps", "rate_y_radps", "rate_z_radps",
    "wind_force_n_n", "wind_force_e_n", "wind_force_d_n",
    "wind_vel_n_mps", "wind_vel_e_mps", "wind_vel_d_mps",
    "sp_roll_rad", "sp_pitch_rad", "sp_yaw_rad", "sp_thrust_norm",
    "rotor1_n", "rotor2_n", "rotor3_n", "rotor4_n",
    "sp_rx_t_s", "sp_rx_count", "sp_rejected_count", "lockstep_timeouts",
)

_UNITS = (
    "t_s: simulated time since start, s (= MAVLink time_boot_ms / 1000)",
    "mode: PX4 flight mode name; armed, landed, failsafe: 0/1",
    "pos_*_m, vel_*_mps: true position / velocity, NED relative to home, m, m/s",
    "roll/pitch/yaw_rad: Z-Y-X Euler angles of q_ned_frd (FRD body to NED), rad",
    "q_w..q_z: attitude quaternion q_ned_frd, scalar first",
    "rate_*_radps: body rates, FRD, rad/s",
    "wind_force_*_n: whole force of the wind on the vehicle (force-acting wind + the drag change of the air velocity), NED, N",
    "wind_vel_*_mps: air velocity (wind) acting through drag, NED, m/s",
    "sp_*: attitude setpoint and collective thrust (0..1) the inner loop tracks",
    "rotorN_n: rotor thrusts, N, PX4 quadx order (1 FR, 2 RL, 3 FL, 4 RR)",
    "sp_rx_t_s: sim time of the last accepted SET_ATTITUDE_TARGET, s (nan: none yet)",
    "sp_rx_count / sp_rejected_count: cumulative accepted / dropped setpoints",
    "lockstep_timeouts: cumulative lockstep waits that ran out of wall time (0: held, or no lockstep)",
)

_ROW = ",".join(["%.6f", "%s", "%d", "%d", "%d"] + ["%.6f"] * 31 + ["%d", "%d", "%d"]) + "\n"


def meta_path(path: str | Path) -> Path:
    """The sidecar of a log: ``truth.csv`` -> ``truth.meta.txt`` (metadata, ``key: value``)."""
    p = Path(path)
    return p.with_name(p.stem + ".meta.txt")


class GroundTruthLog:
    """Writes ground-truth rows to an open text file, decimated to ``log_rate_hz`` if given;
    ``meta`` and the units go to ``meta_out`` (the sidecar), if given."""

    def __init__(self, out: TextIO, *, meta: Iterable[tuple[str, str]] = (),
                 meta_out: TextIO | None = None, physics_dt_s: float,
                 log_rate_hz: float | None = None) -> None:
        if log_rate_hz is not None and not (math.isfinite(log_rate_hz) and log_rate_hz > 0):
            raise ValueError(f"--log-rate-hz: must be > 0, got {log_rate_hz!r}")
        self._out = out
        self._every = 1 if log_rate_hz is None else max(1, round(1.0 / (log_rate_hz * physics_dt_s)))
        self._count = 0
        self.rows_written = 0
        if meta_out is not None:
            meta_out.writelines(f"{key}: {value}\n" for key, value in meta)
            meta_out.writelines(f"{line}\n" for line in _UNITS)
        out.write(",".join(COLUMNS) + "\n")

    def write_batch(self, records: list, status) -> None:
        """Write the records of one batch (``plant.GroundTruth``) with their session status."""
        every = self._every
        mode = status.mode
        armed = int(status.armed)
        failsafe = int(status.failsafe)
        rx_t = status.sp_rx_t_s
        rx_n = status.sp_rx_count
        rej_n = status.sp_rejected_count
        timeouts = status.lockstep_timeouts
        lines = []
        for rec in records:
            self._count += 1
            if (self._count - 1) % every:
                continue
            roll, pitch, yaw = euler_from_quat(rec.q_ned_frd)
            sp_roll, sp_pitch, sp_yaw = euler_from_quat(rec.sp_q_ned_frd)
            p, v, q, w = rec.pos_ned_m, rec.vel_ned_mps, rec.q_ned_frd, rec.rates_frd_radps
            f, a, r = rec.wind_force_ned_n, rec.wind_velocity_ned_mps, rec.rotor_thrust_n
            lines.append(_ROW % (
                rec.t_s, mode, armed, int(rec.landed), failsafe,
                p[0], p[1], p[2], v[0], v[1], v[2], roll, pitch, yaw, q[0], q[1], q[2], q[3],
                w[0], w[1], w[2], f[0], f[1], f[2], a[0], a[1], a[2],
                sp_roll, sp_pitch, sp_yaw, rec.sp_thrust_norm, r[0], r[1], r[2], r[3],
                rx_t, rx_n, rej_n, timeouts))
        if lines:
            self._out.write("".join(lines))
            self.rows_written += len(lines)

    def flush(self) -> None:
        self._out.flush()
