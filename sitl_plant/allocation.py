"""PX4's control allocation for the SIH quadx: normalised torque and thrust → motor commands.

The airframe (10040_sihsim_quadx) puts the rotors at (±1, ±1) with KM ±0.05 (PX4 quadx order:
1 front-right CCW, 2 rear-left CCW, 3 front-left CW, 4 rear-right CW). PX4's pseudo-inverse,
normalised (``normalize_rpy``), gives the mixer

    u_i = T + (1/√2)(−sgn(py_i) τx + sgn(px_i) τy) + sgn(km_i) τz

for collective thrust T (0..1) and normalised torques τ, whatever the arm lengths. With
MC_AIRMODE 0 (PX4's default) the sequential desaturation keeps roll and pitch first: thrust is
only ever reduced, then roll and pitch are scaled down along their own columns, and yaw gets
what is left (with 15 % headroom above full throttle that the final thrust reduction removes).
Commands are clipped to [0, 1]. PX4 SITL's simulated PWM output also rounds them to 0.001 (up to
0.01 N of collective thrust); the plant does not, so that a commanded hover thrust is exact.
"""

from __future__ import annotations

import math

Motors = tuple[float, float, float, float]

_H = 1.0 / math.sqrt(2.0)
ROLL_COLUMN = (-_H, _H, _H, -_H)
PITCH_COLUMN = (_H, -_H, _H, -_H)
YAW_COLUMN = (1.0, 1.0, -1.0, -1.0)
THRUST_COLUMN = (-1.0, -1.0, -1.0, -1.0)
"""The mixer's column for the thrust setpoint's z component (negative is up)."""
YAW_MARGIN = 0.15
"""PX4's MINIMUM_YAW_MARGIN: yaw may use 15 % above full throttle before thrust is reduced."""


def _gain(d: tuple[float, ...], u: list[float], u_max: float) -> float:
    """PX4's computeDesaturationGain: the move along ``d`` that brings ``u`` into [0, u_max]."""
    k_min = k_max = 0.0
    for di, ui in zip(d, u):
        if abs(di) < 0.2:
            continue
        if ui < 0.0:
            k = -ui / di
            k_min, k_max = min(k_min, k), max(k_max, k)
        if ui > u_max:
            k = (u_max - ui) / di
            k_min, k_max = min(k_min, k), max(k_max, k)
    return k_min + k_max


def _desaturate(u: list[float], d: tuple[float, ...], *, increase_only: bool = False,
                u_max: float = 1.0) -> None:
    """PX4's desaturateActuators, in place: a full move along ``d``, then half of what is left."""
    g = _gain(d, u, u_max)
    if increase_only and g < 0.0:
        return
    for i in range(4):
        u[i] += g * d[i]
    g = 0.5 * _gain(d, u, u_max)
    for i in range(4):
        u[i] += g * d[i]


def allocate(thrust_norm: float, torque_norm: tuple[float, float, float]) -> Motors:
    """Motor commands (0..1, PX4 quadx order) for collective thrust (0..1) and normalised torques
    (roll, pitch, yaw; FRD), as PX4's ControlAllocationSequentialDesaturation with airmode off."""
    tx, ty, tz = torque_norm
    u = [ROLL_COLUMN[i] * tx + PITCH_COLUMN[i] * ty + thrust_norm for i in range(4)]
    _desaturate(u, THRUST_COLUMN, increase_only=True)
    _desaturate(u, ROLL_COLUMN)
    _desaturate(u, PITCH_COLUMN)
    for i in range(4):
        u[i] += YAW_COLUMN[i] * tz
    _desaturate(u, YAW_COLUMN, u_max=1.0 + YAW_MARGIN)
    _desaturate(u, THRUST_COLUMN, increase_only=True)
    return tuple(min(max(ui, 0.0), 1.0) for ui in u)  # type: ignore[return-value]


def allocated_torque(motors: Motors) -> tuple[float, float, float]:
    """The normalised torque that motor commands give (the mixer's pseudo-inverse), roll, pitch,
    yaw: what PX4's allocator reports as allocated, to find the unallocated part."""
    return (sum(c * m for c, m in zip(ROLL_COLUMN, motors)) / 2.0,
            sum(c * m for c, m in zip(PITCH_COLUMN, motors)) / 2.0,
            sum(c * m for c, m in zip(YAW_COLUMN, motors)) / 4.0)
