"""Extract one PX4 position-controller step from a PX4 SITL flight for the PID replay test.

    python ulog_position_step.py FLIGHT.ulg COMPANION_LOG.csv OUT.csv

Needs pyulog (``pip install pyulog``; not a dependency of the project: only this extraction
uses it). FLIGHT.ulg is PX4's own log of a ``companion px4 --controller px4-position`` flight
(offboard position setpoints, PX4's mc_pos_control flying them), COMPANION_LOG.csv the
companion's flight log of the same flight (its reference rows, on PX4's boot clock:
``vehicle_time_s``). PX4 logs ``trajectory_setpoint`` at 5 Hz only, so the step's instant comes
from the companion, which sent it.

Writes ``t_s,kind,a,b,c,d,e,f`` rows (PX4 boot time, s), 3 s before the step to 5 s after:

* ``est``: vehicle_local_position, what mc_pos_control read: x, y, z (m), vx, vy, vz (m/s);
* ``acc``: vehicle_local_position_setpoint, what it produced: acceleration n, e, d (m/s²) and the
  velocity setpoint n, e, d (m/s);
* ``ref``: the position setpoint n, e, d (m) sent from this instant on.
"""

import csv
import sys

import numpy as np
from pyulog import ULog

BEFORE_S, AFTER_S = 3.0, 5.0


def main(ulog_path: str, companion_csv: str, out_csv: str) -> None:
    with open(companion_csv, newline="") as f:
        rows = [r for r in csv.DictReader(f) if not r["t_s"].startswith("#") and r["ref_n_m"]]
    t_ref = np.array([float(r["vehicle_time_s"]) for r in rows])
    ref = np.array([[float(r[k]) for k in ("ref_n_m", "ref_e_m", "ref_d_m")] for r in rows])
    mission = np.array([r["phase"] == "mission" for r in rows])
    moved = np.flatnonzero(mission[1:] & (np.abs(np.diff(ref, axis=0)).max(axis=1) > 0.5)) + 1
    t_step = t_ref[moved[0]]
    lo, hi = t_step - BEFORE_S, t_step + AFTER_S

    log = ULog(ulog_path, ["vehicle_local_position", "vehicle_local_position_setpoint"])
    data = {d.name: d.data for d in log.data_list}
    out = []
    lp = data["vehicle_local_position"]
    for i, t in enumerate(lp["timestamp_sample"] * 1e-6):
        if lo <= t <= hi:
            out.append((t, "est", *(lp[k][i] for k in ("x", "y", "z", "vx", "vy", "vz"))))
    sp = data["vehicle_local_position_setpoint"]
    for i, t in enumerate(sp["timestamp"] * 1e-6):
        if lo <= t <= hi:
            out.append((t, "acc", *(sp[f"acceleration[{k}]"][i] for k in range(3)),
                        *(sp[k][i] for k in ("vx", "vy", "vz"))))
    first = np.searchsorted(t_ref, lo, side="right") - 1
    last = ref[first]
    out.append((lo, "ref", *last, "", "", ""))
    for t, r in zip(t_ref[first + 1:], ref[first + 1:]):
        if t > hi:
            break
        if np.any(r != last):
            out.append((t, "ref", *r, "", "", ""))
            last = r
    out.sort(key=lambda row: row[0])
    with open(out_csv, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["t_s", "kind", "a", "b", "c", "d", "e", "f"])
        for row in out:
            w.writerow([f"{row[0]:.6f}", row[1],
                        *(v if v == "" else f"{float(v):.5f}" for v in row[2:])])


if __name__ == "__main__":
    main(*sys.argv[1:4])
