"""The plant: one quadrotor, its PX4-like inner loop, its own position controller, and the wind.

Pure and fixed-step: no clock, no I/O, randomness only from the seed. The server drives it with
``command_*`` and ``advance(until_s)``; every physics step yields a :class:`GroundTruth` record.

Per physics step (default 500 Hz): sample the wind at the step start → (in hold/land/take-off) the
position controller makes an attitude setpoint → on an inner-loop tick (250 Hz, as PX4 SIH's) PX4's
attitude and rate controllers and allocation make motor commands, held until the next tick →
RK4 over the step (rotor lag solved exactly) → ground contact. Wind components acting as a force add to the
external force (N, NED); those acting as an air velocity add to the air velocity (m/s, NED) that
the drag sees; Dryden turbulence acting as a force becomes the drag force on a vehicle at rest.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from sitl_plant.dryden import DrydenTurbulence
from sitl_plant.dynamics import PD, PE, PN, VD, VE, VN, QuadrotorDynamics, rest_on_ground
from sitl_plant.inner_loop import INNER_LOOP_RATE_HZ, AttitudeController
from sitl_plant.position_control import PositionController
from sitl_plant.rotation import (QUAT_IDENTITY, Quat, Vec3, euler_from_quat, quat_from_euler,
                                 quat_from_yaw)
from sitl_plant.scenario import Scenario
from sitl_plant.vehicle import AttitudeControlParams, VehicleParams
from sitl_plant.wind import WindProcess

_TAKEOFF_BRAKE_MPS2 = 1.0
MIN_PHYSICS_RATE_HZ = INNER_LOOP_RATE_HZ
MAX_PHYSICS_RATE_HZ = 20_000.0  # 50 µs steps; beyond this a step costs more than it simulates
"""Lowest physics rate: the inner loop runs every ``round(rate / 250)`` physics steps, so at
250 Hz (PX4 SIH's) whenever the physics rate is a multiple of 250 Hz (default 500 Hz)."""
POSITION_CONTROL_RATE_HZ = 100.0
"""The plant's position controller runs at about this rate (PX4's runs on each local position
estimate, ~100 Hz); the inner loop runs every physics step."""

MODES = ("off", "attitude", "position", "land", "takeoff")
"""Plant control modes: rotors off; external attitude setpoint (offboard); hold/goto a position;
land; take off to an altitude and hold."""


@dataclass(frozen=True, slots=True)
class VehicleState:
    """True state. Arrays: position/velocity/acceleration NED (m, m/s, m/s²), ``q_ned_frd``
    (w, x, y, z), body rates FRD (rad/s), rotor thrusts (N, PX4 quadx order)."""

    pos_ned_m: np.ndarray
    vel_ned_mps: np.ndarray
    acc_ned_mps2: np.ndarray
    q_ned_frd: np.ndarray
    rates_frd_radps: np.ndarray
    rotor_thrust_n: np.ndarray

    @property
    def euler_rad(self) -> Vec3:
        """(roll, pitch, yaw) in rad."""
        return euler_from_quat(tuple(self.q_ned_frd))


@dataclass(frozen=True, slots=True)
class GroundTruth:
    """One physics step: the state at its end ``t_s``, and what acted during the step.

    Tuples of floats (cheap to make); ``state`` builds the numpy view on demand.
    """

    t_s: float
    mode: str
    landed: bool
    pos_ned_m: Vec3
    vel_ned_mps: Vec3
    acc_ned_mps2: Vec3
    q_ned_frd: Quat
    rates_frd_radps: Vec3
    rotor_thrust_n: tuple[float, float, float, float]
    wind_force_ned_n: Vec3
    """The whole force of the wind (N): force-acting components plus the drag change that the
    air velocity causes at the vehicle's velocity."""
    wind_velocity_ned_mps: Vec3
    """The air velocity (m/s) of the velocity-acting components."""
    sp_q_ned_frd: Quat
    sp_thrust_norm: float

    @property
    def state(self) -> VehicleState:
        return VehicleState(np.array(self.pos_ned_m), np.array(self.vel_ned_mps),
                            np.array(self.acc_ned_mps2), np.array(self.q_ned_frd),
                            np.array(self.rates_frd_radps), np.array(self.rotor_thrust_n))

    @property
    def euler_rad(self) -> Vec3:
        """Vehicle (roll, pitch, yaw), rad."""
        return euler_from_quat(self.q_ned_frd)

    @property
    def sp_euler_rad(self) -> Vec3:
        """Tracked setpoint (roll, pitch, yaw), rad."""
        return euler_from_quat(self.sp_q_ned_frd)


def _finite(*values: float) -> bool:
    return all(math.isfinite(v) for v in values)


class Plant:
    """A simulated PX4 quadrotor in wind (see the module docstring). A little over 300 lines:
    its commands, queries and physics step share one state vector, and splitting them would
    put that state behind an interface for no reader's gain."""

    def __init__(self, vehicle: VehicleParams, scenario: Scenario, *, seed: int = 0,
                 physics_rate_hz: float = 500.0, ground_level_m: float = 0.0) -> None:
        if not (math.isfinite(physics_rate_hz)
                and MIN_PHYSICS_RATE_HZ <= physics_rate_hz <= MAX_PHYSICS_RATE_HZ):
            raise ValueError(f"physics_rate_hz: must be within {MIN_PHYSICS_RATE_HZ:g}.."
                             f"{MAX_PHYSICS_RATE_HZ:g} (the inner loop runs at the lower bound), "
                             f"got {physics_rate_hz!r}")
        if not math.isfinite(ground_level_m):
            raise ValueError(f"ground_level_m: must be finite, got {ground_level_m!r}")
        self.vehicle = vehicle
        self.dt_s = 1.0 / physics_rate_hz
        self.ground_d_m = -ground_level_m  # NED down coordinate of the ground plane
        self._dyn = QuadrotorDynamics(vehicle, self.dt_s)
        self._inner_every = max(1, round(physics_rate_hz / INNER_LOOP_RATE_HZ))
        self._inner_phase = 0
        self._att = AttitudeController(vehicle.attitude_control, self._inner_every * self.dt_s)
        self._cmd = (0.0, 0.0, 0.0, 0.0)
        self._pos = PositionController(vehicle)
        self._seeds = np.random.SeedSequence(seed)
        self._steps = 0
        self._x = [0.0, 0.0, self.ground_d_m, 0.0, 0.0, 0.0, *QUAT_IDENTITY, 0.0, 0.0, 0.0]
        self._acc: Vec3 = (0.0, 0.0, 0.0)
        self._rotors = (0.0, 0.0, 0.0, 0.0)
        self._landed = True
        self._mode = "off"
        self._q_sp: Quat = QUAT_IDENTITY
        self._thrust_sp = 0.0
        self._yaw_rate_ff = 0.0
        self._pos_sp: Vec3 = (0.0, 0.0, self.ground_d_m)
        self._vel_ff: Vec3 = (0.0, 0.0, 0.0)
        self._yaw_sp = 0.0
        self._takeoff_target_d = self.ground_d_m
        self._pos_every = max(1, round(physics_rate_hz / POSITION_CONTROL_RATE_HZ))
        self._pos_phase = 0
        self._wind_force: Vec3 = (0.0, 0.0, 0.0)
        self._wind_air: Vec3 = (0.0, 0.0, 0.0)
        self.set_scenario(scenario, time_origin_s=0.0)

    # --- time and scenario ----------------------------------------------------------------------

    @property
    def time_s(self) -> float:
        """Simulated time since start, s (an exact multiple of the physics step)."""
        return self._steps * self.dt_s

    @property
    def scenario(self) -> Scenario:
        return self._scenario

    def set_scenario(self, scenario: Scenario, *, time_origin_s: float | None = None) -> None:
        """Replace the wind from the next physics step on.

        Scenario times (gust start/end) count from ``time_origin_s`` (default: now). Each call draws
        fresh, seed-derived generators, so a run with the same calls is reproducible.
        """
        self._scenario = scenario
        self._scenario_origin_s = self.time_s if time_origin_s is None else time_origin_s
        self._force_procs: list[WindProcess] = []
        self._air_procs: list[WindProcess] = []
        self._drag_force_procs: list[WindProcess] = []
        for component, child in zip(scenario.wind, self._seeds.spawn(len(scenario.wind))):
            proc = component.model.start(np.random.default_rng(child), self.dt_s)
            if component.acts_as == "velocity":
                self._air_procs.append(proc)
            elif isinstance(component.model, DrydenTurbulence):
                self._drag_force_procs.append(proc)
            else:
                self._force_procs.append(proc)

    def place(self, pos_ned_m, *, vel_ned_mps=(0.0, 0.0, 0.0), q_ned_frd=QUAT_IDENTITY,
              rates_frd_radps=(0.0, 0.0, 0.0), rotor_thrust_n=None) -> None:
        """Put the vehicle into a given state (tests, or spawning in the air).

        ``rotor_thrust_n`` defaults to hover-balanced rotors above the ground, stopped on it.
        A position at or below the ground puts the vehicle at rest on the ground.
        """
        values = [*map(float, pos_ned_m), *map(float, vel_ned_mps), *map(float, q_ned_frd),
                  *map(float, rates_frd_radps)]
        if len(values) != 13 or not _finite(*values):
            raise ValueError("place: need finite pos (3), vel (3), q (4) and rates (3)")
        q = values[6:10]
        n = math.sqrt(sum(c * c for c in q))
        if n < 1e-6:
            raise ValueError(f"q_ned_frd: zero quaternion {q_ned_frd!r}")
        values[6:10] = [c / n for c in q]
        landed = values[PD] >= self.ground_d_m
        if landed:
            values = rest_on_ground(values, self.ground_d_m)
        if rotor_thrust_n is None:
            each = 0.0 if landed else self.vehicle.mass_kg * self.vehicle.gravity_mps2 / 4
            rotor_thrust_n = (each,) * 4
        rotors = tuple(float(f) for f in rotor_thrust_n)
        if len(rotors) != 4 or not _finite(*rotors):
            raise ValueError(f"rotor_thrust_n: need 4 finite values, got {rotor_thrust_n!r}")
        self._x, self._rotors, self._acc, self._landed = values, rotors, (0.0, 0.0, 0.0), landed
        self._att.reset()
        self._pos.reset()

    # --- commands ---------------------------------------------------------------------------------

    def command_attitude(self, q_ned_frd, thrust_norm: float,
                         yaw_rate_radps: float | None = None) -> None:
        """Track an attitude setpoint (offboard): ``q_ned_frd`` (w, x, y, z), collective 0..1.

        Raises ValueError (and keeps the previous setpoint) on NaN/inf, a quaternion whose norm is
        not within 1 ± 0.05, or thrust outside [0, 1]."""
        try:
            q = tuple(float(c) for c in q_ned_frd)
        except (TypeError, ValueError):
            raise ValueError(f"q_ned_frd: must be 4 numbers, got {q_ned_frd!r}") from None
        if len(q) != 4 or not _finite(*q):
            raise ValueError(f"q_ned_frd: must be 4 finite numbers, got {q_ned_frd!r}")
        n = math.sqrt(sum(c * c for c in q))
        if abs(n - 1.0) > 0.05:
            raise ValueError(f"q_ned_frd: norm {n:.4f} is not 1")
        try:
            thrust = float(thrust_norm)
            yaw_rate = 0.0 if yaw_rate_radps is None else float(yaw_rate_radps)
        except (TypeError, ValueError):
            raise ValueError(f"thrust_norm/yaw_rate_radps: must be numbers, got {thrust_norm!r}, "
                             f"{yaw_rate_radps!r}") from None
        if not (math.isfinite(thrust) and 0.0 <= thrust <= 1.0):
            raise ValueError(f"thrust_norm: must be within [0, 1], got {thrust_norm!r}")
        if not math.isfinite(yaw_rate):
            raise ValueError(f"yaw_rate_radps: must be finite, got {yaw_rate_radps!r}")
        self._enter("attitude")
        self._q_sp = (q[0] / n, q[1] / n, q[2] / n, q[3] / n)
        self._thrust_sp = thrust
        self._yaw_rate_ff = yaw_rate

    def command_attitude_euler(self, roll_rad: float, pitch_rad: float, yaw_rad: float,
                               thrust_norm: float, yaw_rate_radps: float | None = None) -> None:
        """:meth:`command_attitude` with Z-Y-X Euler angles (rad) instead of a quaternion."""
        if not _finite(roll_rad, pitch_rad, yaw_rad):
            raise ValueError(f"roll/pitch/yaw: must be finite, got {roll_rad!r}, {pitch_rad!r}, "
                             f"{yaw_rad!r}")
        self.command_attitude(quat_from_euler(roll_rad, pitch_rad, yaw_rad), thrust_norm,
                              yaw_rate_radps)

    def command_position(self, pos_ned_m, yaw_rad: float) -> None:
        """Hold / go to ``pos_ned_m`` (NED, m) with heading ``yaw_rad`` using the internal
        position controller (speed-limited as PX4's MPC_XY_CRUISE, MPC_Z_VEL_MAX_*)."""
        try:
            p = tuple(float(c) for c in pos_ned_m)
            yaw_rad = float(yaw_rad)
        except (TypeError, ValueError):
            raise ValueError(f"pos_ned_m/yaw_rad: must be numbers, got {pos_ned_m!r}, "
                             f"{yaw_rad!r}") from None
        if len(p) != 3 or not _finite(*p, yaw_rad):
            raise ValueError(f"pos_ned_m/yaw_rad: must be finite, got {pos_ned_m!r}, {yaw_rad!r}")
        self._enter("position")
        self._pos_sp, self._vel_ff, self._yaw_sp = p, (0.0, 0.0, 0.0), yaw_rad

    def hold_position(self) -> None:
        """Hold the current position and heading (PX4 AUTO.LOITER / failsafe position hold)."""
        x = self._x
        self.command_position((x[PN], x[PE], min(x[PD], self.ground_d_m)), self._yaw())

    def command_land(self) -> None:
        """Hold the current horizontal position, descend at MPC_LAND_SPEED, stop the rotors once
        on the ground."""
        x = self._x
        self._enter("land")
        self._pos_sp = (x[PN], x[PE], math.nan)
        self._vel_ff = (0.0, 0.0, self.vehicle.position_control.land_speed_mps)
        self._yaw_sp = self._yaw()

    def command_descend(self) -> None:
        """Emergency descent as PX4's Descend task: level (no horizontal control, so the wind
        carries it), down at MPC_LAND_SPEED, rotors off once on the ground."""
        self._enter("land")
        self._pos_sp = (math.nan, math.nan, math.nan)
        self._vel_ff = (math.nan, math.nan, self.vehicle.position_control.land_speed_mps)
        self._yaw_sp = self._yaw()

    def command_takeoff(self, altitude_m: float) -> None:
        """Climb at MPC_TKO_SPEED to ``altitude_m`` above the ground and hold there."""
        if not (math.isfinite(altitude_m) and altitude_m > 0):
            raise ValueError(f"altitude_m: must be > 0, got {altitude_m!r}")
        x = self._x
        self._enter("takeoff")
        self._takeoff_target_d = self.ground_d_m - altitude_m
        self._pos_sp = (x[PN], x[PE], min(x[PD], self.ground_d_m))
        self._vel_ff = (0.0, 0.0, 0.0)
        self._yaw_sp = self._yaw()

    def command_motors_off(self) -> None:
        """Disarmed: rotor commands 0, the rotors spin down with their time constant."""
        self._enter("off")
        self._thrust_sp = 0.0

    def _enter(self, mode: str) -> None:
        self._pos_phase = 0  # a new command takes effect on the next step
        if mode != self._mode:
            if mode in ("off", "attitude") or self._mode in ("off", "attitude"):
                self._pos.reset()
            if self._mode == "off":
                self._att.reset()
            self._mode = mode

    def set_attitude_params(self, params: AttitudeControlParams) -> None:
        """New inner-loop gains (MC_* parameters) from the next inner-loop tick on."""
        self.vehicle = replace(self.vehicle, attitude_control=params)
        self._att.set_params(params)

    # --- queries ----------------------------------------------------------------------------------

    @property
    def mode(self) -> str:
        """One of :data:`MODES`."""
        return self._mode

    @property
    def landed(self) -> bool:
        """Resting on the ground."""
        return self._landed

    @property
    def state(self) -> VehicleState:
        x = self._x
        return VehicleState(np.array(x[0:3]), np.array(x[3:6]), np.array(self._acc),
                            np.array(x[6:10]), np.array(x[10:13]), np.array(self._rotors))

    @property
    def attitude_target(self) -> tuple[np.ndarray, float]:
        """(q_ned_frd, thrust_norm) the inner loop tracks now."""
        return np.array(self._q_sp), self._thrust_sp

    @property
    def wind_now(self) -> tuple[np.ndarray, np.ndarray]:
        """(force_ned_n, air_velocity_ned_mps) of the last physics step (see GroundTruth)."""
        return np.array(self._wind_force), np.array(self._wind_air)

    @property
    def hover_thrust_norm(self) -> float:
        return self.vehicle.hover_thrust_norm

    def _yaw(self) -> float:
        return euler_from_quat(tuple(self._x[6:10]))[2]

    # --- simulation -------------------------------------------------------------------------------

    def advance(self, until_s: float) -> list[GroundTruth]:
        """Run fixed physics steps until ``time_s >= until_s``; one record per step."""
        if not math.isfinite(until_s):
            raise ValueError(f"until_s: must be finite, got {until_s!r}")
        out = []
        n_end = math.ceil(until_s / self.dt_s - 1e-9)
        while self._steps < n_end:
            out.append(self.step())
        return out

    def _sample_wind(self, t_s: float, height_m: float) -> tuple[Vec3, Vec3]:
        x = self._x
        pos = (x[PN], x[PE], x[PD])
        fn = fe = fd = 0.0
        for proc in self._force_procs:
            f = proc.sample(t_s, pos, height_m)
            fn, fe, fd = fn + f[0], fe + f[1], fd + f[2]
        if self._drag_force_procs:
            kv, kv2 = self.vehicle.drag_linear_n_per_mps, self.vehicle.drag_quadratic_n_per_mps2
            for proc in self._drag_force_procs:
                w = proc.sample(t_s, pos, height_m)
                k = kv + kv2 * math.sqrt(w[0] ** 2 + w[1] ** 2 + w[2] ** 2)
                fn, fe, fd = fn + k * w[0], fe + k * w[1], fd + k * w[2]
        an = ae = ad = 0.0
        for proc in self._air_procs:
            w = proc.sample(t_s, pos, height_m)
            an, ae, ad = an + w[0], ae + w[1], ad + w[2]
        return (fn, fe, fd), (an, ae, ad)

    def _force_of_wind(self, force: Vec3, air: Vec3) -> Vec3:
        """The whole force the wind exerts (N, NED): the force-acting components plus what the
        air velocity changes in the drag at the vehicle's current velocity."""
        if air == (0.0, 0.0, 0.0):
            return force
        x = self._x
        kv, kv2 = self.vehicle.drag_linear_n_per_mps, self.vehicle.drag_quadratic_n_per_mps2
        v = (x[VN], x[VE], x[VD])
        rel = (v[0] - air[0], v[1] - air[1], v[2] - air[2])
        speed_rel, speed = math.sqrt(sum(c * c for c in rel)), math.sqrt(sum(c * c for c in v))
        return tuple(f - (kv + kv2 * speed_rel) * r + (kv + kv2 * speed) * vi
                     for f, r, vi in zip(force, rel, v))

    def _advance_takeoff_reference(self, dt: float) -> None:
        """Move the take-off setpoint up at MPC_TKO_SPEED, braking at 1 m/s² before the target
        (a smooth reference as PX4's take-off trajectory, so the climb rate is the set one)."""
        n, e, ref_d = self._pos_sp
        remaining = ref_d - self._takeoff_target_d
        speed = min(self.vehicle.position_control.takeoff_speed_mps,
                    math.sqrt(2.0 * _TAKEOFF_BRAKE_MPS2 * max(remaining, 0.0)))
        ref_d = max(self._takeoff_target_d, ref_d - speed * dt)
        self._pos_sp = (n, e, ref_d)
        self._vel_ff = (0.0, 0.0, -speed if ref_d > self._takeoff_target_d else 0.0)

    def step(self) -> GroundTruth:
        """Advance one physics step."""
        x, dt = self._x, self.dt_s
        t_wind = self.time_s - self._scenario_origin_s
        force, air = self._sample_wind(t_wind, self.ground_d_m - x[PD])
        self._wind_force, self._wind_air = self._force_of_wind(force, air), air

        mode = self._mode
        q = (x[6], x[7], x[8], x[9])
        if mode in ("position", "land", "takeoff"):
            if mode == "land" and self._landed:
                self._q_sp, self._thrust_sp = quat_from_yaw(self._yaw_sp), 0.0
            elif self._pos_phase == 0:
                pos_dt = self._pos_every * dt
                if mode == "takeoff":
                    self._advance_takeoff_reference(pos_dt)
                self._q_sp, self._thrust_sp = self._pos.update(
                    (x[0], x[1], x[2]), (x[3], x[4], x[5]), self._acc, self._pos_sp,
                    self._vel_ff, self._yaw_sp, pos_dt, integrate=not self._landed)
            self._pos_phase = (self._pos_phase + 1) % self._pos_every
        if mode == "off" or (mode == "land" and self._landed):
            self._att.reset()
            self._cmd = (0.0, 0.0, 0.0, 0.0)
            self._inner_phase = 0
        else:
            if self._inner_phase == 0:
                t_max = self.vehicle.rotor_thrust_max_n
                u = self._att.update(q, (x[10], x[11], x[12]), self._q_sp, self._thrust_sp,
                                     self._yaw_rate_ff, integrate=not self._landed)
                self._cmd = (u[0] * t_max, u[1] * t_max, u[2] * t_max, u[3] * t_max)
            self._inner_phase = (self._inner_phase + 1) % self._inner_every
        cmd = self._cmd
        xn, rotors = self._dyn.step(x, self._rotors, cmd, force, air)
        self._landed = xn[PD] >= self.ground_d_m
        if self._landed:  # the ground holds it (a touchdown impulse is not reported)
            xn = rest_on_ground(xn, self.ground_d_m)
            self._acc = (0.0, 0.0, 0.0)
        else:
            self._acc = ((xn[VN] - x[VN]) / dt, (xn[VE] - x[VE]) / dt, (xn[VD] - x[VD]) / dt)
        self._x, self._rotors = xn, rotors
        self._steps += 1
        return GroundTruth(self.time_s, mode, self._landed, (xn[0], xn[1], xn[2]),
                           (xn[3], xn[4], xn[5]), self._acc, (xn[6], xn[7], xn[8], xn[9]),
                           (xn[10], xn[11], xn[12]), rotors, self._wind_force, air, self._q_sp,
                           self._thrust_sp)
