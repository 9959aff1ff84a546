"""Vehicle parameters: airframe, rotors, drag and the PX4-like controller gains, from TOML.

The bundled ``vehicles/quadx.toml`` holds PX4 SIH's quadx defaults (SIH_MASS, SIH_IXX.., SIH_T_MAX,
SIH_Q_MAX, SIH_L_ROLL/SIH_L_PITCH, SIH_KDV, SIH_KDW, SIH_T_TAU), so a tuning that flies this plant
flies PX4 SITL with SIH. Every field name carries its unit. Bad values raise :class:`ConfigError`
naming the field.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any, Mapping

from sitl_plant.config import (ConfigError, check_fields, check_finite, check_non_negative,
                               check_non_negative_triple, check_positive, check_triple,
                               dataclass_from_table, from_toml)

GRAVITY_MPS2 = 9.80665  # PX4's CONSTANTS_ONE_G
Vec3 = tuple[float, float, float]


# --- controller gains ------------------------------------------------------------------------------


INNER_LOOP_PARAM_RANGES: dict[str, tuple[float, float | None]] = {
    "MC_ROLL_P": (0.0, 12.0), "MC_PITCH_P": (0.0, 12.0), "MC_YAW_P": (0.0, 5.0),
    "MC_YAW_WEIGHT": (0.0, 1.0),
    "MC_ROLLRATE_MAX": (0.0, 1800.0), "MC_PITCHRATE_MAX": (0.0, 1800.0),
    "MC_YAWRATE_MAX": (0.0, 1800.0),
    "MC_ROLLRATE_P": (0.01, 0.5), "MC_ROLLRATE_I": (0.0, None), "MC_ROLLRATE_D": (0.0, 0.01),
    "MC_ROLLRATE_FF": (0.0, None), "MC_ROLLRATE_K": (0.01, 5.0), "MC_RR_INT_LIM": (0.0, None),
    "MC_PITCHRATE_P": (0.01, 0.6), "MC_PITCHRATE_I": (0.0, None), "MC_PITCHRATE_D": (0.0, None),
    "MC_PITCHRATE_FF": (0.0, None), "MC_PITCHRATE_K": (0.01, 5.0), "MC_PR_INT_LIM": (0.0, None),
    "MC_YAWRATE_P": (0.0, 0.6), "MC_YAWRATE_I": (0.0, None), "MC_YAWRATE_D": (0.0, None),
    "MC_YAWRATE_FF": (0.0, None), "MC_YAWRATE_K": (0.01, 5.0), "MC_YR_INT_LIM": (0.0, None),
    "MC_YAW_TQ_CUTOFF": (0.0, 10.0), "IMU_GYRO_CUTOFF": (0.0, 1000.0),
    "IMU_DGYRO_CUTOFF": (0.0, 1000.0),
}
"""PX4's ranges (min, max; None = no maximum) of the inner-loop parameters, from
mc_att_control_params.c, mc_rate_control_params.c and the sensors module at PX4 a70a558."""

UNBOUNDED_PARAM_CAP = 100.0
"""Where PX4 gives no maximum, the plant still refuses values above this (100 times the
largest PX4 default of any of them): a PARAM_SET of 1e38 would otherwise overflow the rate
controller's arithmetic to inf and NaN."""


def inner_loop_param_range(name: str) -> tuple[float, float]:
    """(min, max) the plant accepts for an inner-loop parameter: PX4's, capped where PX4 has
    no maximum."""
    low, high = INNER_LOOP_PARAM_RANGES[name]
    return low, UNBOUNDED_PARAM_CAP if high is None else high


@dataclass(frozen=True)
class AttitudeControlParams:
    """PX4's attitude controller (mc_att_control), rate controller (mc_rate_control) and the gyro
    filters in front of it (sensors), under PX4's parameter names lowercased; defaults are PX4's
    at a70a558 (what PX4 SITL's SIH quadx flies with).

    Units as PX4 has them: attitude P in (rad/s)/rad; rate limits in deg/s; rate P, I, D, FF give
    a *normalised* torque (the control allocation turns ±1 into full differential thrust) per
    rad/s, rad and rad/s² of rate error; K multiplies P, I and D (not FF, not the integrator
    limits); cut-off frequencies in Hz (0 = no filter).
    """

    mc_roll_p: float = 4.0
    """Roll attitude error (rad) → roll-rate setpoint (rad/s)."""
    mc_pitch_p: float = 4.0
    mc_yaw_p: float = 2.8
    mc_yaw_weight: float = 0.4
    """Share of yaw in the attitude error, 0..1: tilt comes first."""
    mc_rollrate_max: float = 220.0
    """Rate setpoint limits, deg/s."""
    mc_pitchrate_max: float = 220.0
    mc_yawrate_max: float = 200.0
    mc_rollrate_p: float = 0.15
    mc_rollrate_i: float = 0.2
    mc_rollrate_d: float = 0.003
    mc_rollrate_ff: float = 0.0
    mc_rollrate_k: float = 1.0
    mc_rr_int_lim: float = 0.3
    """Bound of the roll integrator, normalised torque."""
    mc_pitchrate_p: float = 0.15
    mc_pitchrate_i: float = 0.2
    mc_pitchrate_d: float = 0.003
    mc_pitchrate_ff: float = 0.0
    mc_pitchrate_k: float = 1.0
    mc_pr_int_lim: float = 0.3
    mc_yawrate_p: float = 0.2
    mc_yawrate_i: float = 0.1
    mc_yawrate_d: float = 0.0
    mc_yawrate_ff: float = 0.0
    mc_yawrate_k: float = 1.0
    mc_yr_int_lim: float = 0.3
    mc_yaw_tq_cutoff: float = 2.0
    """Low-pass on the yaw torque setpoint, Hz."""
    imu_gyro_cutoff: float = 40.0
    """Second-order Butterworth low-pass on the gyro that the rate loop uses, Hz."""
    imu_dgyro_cutoff: float = 20.0
    """First-order low-pass on the derivative of the filtered gyro (the D term), Hz."""

    def __post_init__(self) -> None:
        for name in INNER_LOOP_PARAM_RANGES:
            low, high = inner_loop_param_range(name)
            value = getattr(self, name.lower())
            check_finite(name.lower(), value)
            # a value that came as float32 (PARAM_SET) may sit just outside the decimal bound
            slack = 2.0 ** -23 * max(abs(low), abs(high))
            if value < low - slack or value > high + slack:
                whose = "PX4's range" if INNER_LOOP_PARAM_RANGES[name][1] is not None else \
                    "the plant's range (PX4 gives no maximum)"
                raise ConfigError(f"{name.lower()}: {value!r} is outside {whose} "
                                  f"[{low:g}, {high:g}] ({name})")

    def px4_values(self) -> dict[str, float]:
        """The parameters by their PX4 names."""
        return {name: getattr(self, name.lower()) for name in INNER_LOOP_PARAM_RANGES}

    @property
    def attitude_p_per_s(self) -> Vec3:
        return (self.mc_roll_p, self.mc_pitch_p, self.mc_yaw_p)

    @property
    def rate_max_radps(self) -> Vec3:
        return tuple(math.radians(v) for v in (self.mc_rollrate_max, self.mc_pitchrate_max,
                                               self.mc_yawrate_max))  # type: ignore[return-value]

    def rate_gains(self) -> tuple[Vec3, Vec3, Vec3, Vec3, Vec3]:
        """(K·P, K·I, K·D, FF, integrator limit) per axis (roll, pitch, yaw), as PX4's
        MulticopterRateControl builds them."""
        axes = (("rollrate", "rr"), ("pitchrate", "pr"), ("yawrate", "yr"))
        k = [getattr(self, f"mc_{a}_k") for a, _ in axes]
        return (tuple(ki * getattr(self, f"mc_{a}_p") for ki, (a, _) in zip(k, axes)),
                tuple(ki * getattr(self, f"mc_{a}_i") for ki, (a, _) in zip(k, axes)),
                tuple(ki * getattr(self, f"mc_{a}_d") for ki, (a, _) in zip(k, axes)),
                tuple(getattr(self, f"mc_{a}_ff") for a, _ in axes),
                tuple(getattr(self, f"mc_{s}_int_lim") for _, s in axes))  # type: ignore[return-value]


@dataclass(frozen=True)
class PositionControlParams:
    """The plant's own position/velocity controller (hold, land, take-off), after PX4's MPC_*.

    Triples are (north, east, down) or (xy, xy, z) as PX4 splits them.
    """

    pos_p_per_s: tuple[float, float, float] = (0.95, 0.95, 1.0)
    """Position error (m) → velocity setpoint (m/s) (MPC_XY_P, MPC_Z_P)."""
    vel_p_per_s: tuple[float, float, float] = (1.8, 1.8, 4.0)
    """Velocity error (m/s) → acceleration (m/s²) (MPC_XY_VEL_P_ACC, MPC_Z_VEL_P_ACC)."""
    vel_i_per_s2: tuple[float, float, float] = (0.4, 0.4, 2.0)
    """Integrated velocity error (m) → acceleration (m/s²) (MPC_XY_VEL_I_ACC, MPC_Z_VEL_I_ACC)."""
    vel_d: tuple[float, float, float] = (0.2, 0.2, 0.0)
    """Acceleration (m/s²) → acceleration command, dimensionless (MPC_XY_VEL_D_ACC, ..)."""
    vel_max_xy_mps: float = 5.0
    """Horizontal speed limit (MPC_XY_CRUISE)."""
    vel_max_up_mps: float = 3.0
    """Climb speed limit (MPC_Z_VEL_MAX_UP)."""
    vel_max_down_mps: float = 1.5
    """Descent speed limit (MPC_Z_VEL_MAX_DN)."""
    land_speed_mps: float = 0.7
    """Descent speed when landing (MPC_LAND_SPEED)."""
    takeoff_speed_mps: float = 1.5
    """Climb speed when taking off (MPC_TKO_SPEED)."""
    tilt_max_deg: float = 45.0
    """Tilt limit (MPC_TILTMAX_AIR)."""
    thrust_min_norm: float = 0.12
    """Lowest collective thrust in flight, 0..1 (MPC_THR_MIN)."""
    thrust_max_norm: float = 1.0
    """Highest collective thrust, 0..1 (MPC_THR_MAX)."""

    def __post_init__(self) -> None:
        check_fields(self, check_non_negative_triple, "pos_p_per_s", "vel_p_per_s",
                     "vel_i_per_s2", "vel_d")
        check_fields(self, check_positive, "vel_max_xy_mps", "vel_max_up_mps", "vel_max_down_mps",
                     "land_speed_mps", "takeoff_speed_mps", "tilt_max_deg", "thrust_max_norm")
        if self.tilt_max_deg >= 90.0:
            raise ConfigError(f"tilt_max_deg: must be < 90, got {self.tilt_max_deg!r}")
        check_non_negative("thrust_min_norm", self.thrust_min_norm)
        if not self.thrust_min_norm < self.thrust_max_norm <= 1.0:
            raise ConfigError("thrust_max_norm: need thrust_min_norm < thrust_max_norm <= 1, got "
                              f"{self.thrust_min_norm!r}, {self.thrust_max_norm!r}")


# --- the vehicle -------------------------------------------------------------------------------------


@dataclass(frozen=True)
class VehicleParams:
    """A quadrotor in X configuration (PX4 quadx motor order), defaults = PX4 SIH quadx.

    Rotors: 1 front-right (CCW), 2 rear-left (CCW), 3 front-left (CW), 4 rear-right (CW).
    """

    name: str = "quadx"
    """Label for logs."""
    mass_kg: float = 1.0
    """Total mass (SIH_MASS)."""
    inertia_kgm2: tuple[float, float, float] = (0.025, 0.025, 0.030)
    """Principal moments of inertia about FRD x, y, z (SIH_IXX, SIH_IYY, SIH_IZZ)."""
    rotor_thrust_max_n: float = 5.0
    """Maximum thrust of one rotor (SIH_T_MAX)."""
    rotor_torque_max_nm: float = 0.1
    """Reaction torque of one rotor at maximum thrust (SIH_Q_MAX)."""
    arm_roll_m: float = 0.2
    """Moment arm of each rotor about the roll axis (SIH_L_ROLL)."""
    arm_pitch_m: float = 0.2
    """Moment arm of each rotor about the pitch axis (SIH_L_PITCH)."""
    drag_linear_n_per_mps: float = 1.0
    """Linear drag on the air-relative velocity (SIH_KDV)."""
    drag_quadratic_n_per_mps2: float = 0.0
    """Quadratic drag, force = k·|v_rel|·v_rel (0 in SIH)."""
    drag_rotational_nm_per_radps: float = 0.025
    """Rotational drag on the body rates (SIH_KDW)."""
    motor_time_constant_s: float = 0.05
    """First-order lag of rotor thrust (SIH_T_TAU)."""
    gravity_mps2: float = GRAVITY_MPS2
    """Gravitational acceleration."""
    attitude_control: AttitudeControlParams = field(default_factory=AttitudeControlParams)
    """Inner loop gains."""
    position_control: PositionControlParams = field(default_factory=PositionControlParams)
    """Gains and limits of the plant's own position controller."""

    def __post_init__(self) -> None:
        if not isinstance(self.name, str):
            raise ConfigError(f"name: must be a string, got {self.name!r}")
        check_fields(self, check_positive, "mass_kg", "rotor_thrust_max_n", "rotor_torque_max_nm",
                     "arm_roll_m", "arm_pitch_m", "motor_time_constant_s", "gravity_mps2")
        check_triple("inertia_kgm2", self.inertia_kgm2, check_positive)
        check_fields(self, check_non_negative, "drag_linear_n_per_mps",
                     "drag_quadratic_n_per_mps2", "drag_rotational_nm_per_radps")
        if not isinstance(self.attitude_control, AttitudeControlParams):
            raise ConfigError("attitude_control: must be AttitudeControlParams")
        if not isinstance(self.position_control, PositionControlParams):
            raise ConfigError("position_control: must be PositionControlParams")
        if self.hover_thrust_norm >= self.position_control.thrust_max_norm:
            raise ConfigError(f"rotor_thrust_max_n: the vehicle cannot hover (hover thrust "
                              f"{self.hover_thrust_norm:.3f} of the maximum)")

    @property
    def thrust_max_n(self) -> float:
        """Total thrust at collective 1.0 (4·T_max)."""
        return 4.0 * self.rotor_thrust_max_n

    @property
    def hover_thrust_norm(self) -> float:
        """Normalised collective thrust that balances the weight, m·g/(4·T_max) (MPC_THR_HOVER)."""
        return self.mass_kg * self.gravity_mps2 / self.thrust_max_n


SIH_FIELDS = {
    "SIH_MASS": "mass_kg", "SIH_T_MAX": "rotor_thrust_max_n", "SIH_Q_MAX": "rotor_torque_max_nm",
    "SIH_L_ROLL": "arm_roll_m", "SIH_L_PITCH": "arm_pitch_m", "SIH_KDV": "drag_linear_n_per_mps",
    "SIH_KDW": "drag_rotational_nm_per_radps", "SIH_T_TAU": "motor_time_constant_s",
}
"""PX4 SIH's airframe parameters and the VehicleParams field each one is."""
SIH_INERTIA = ("SIH_IXX", "SIH_IYY", "SIH_IZZ")


def px4_params_of(vehicle: VehicleParams) -> dict[str, float]:
    """The vehicle's SIH_* airframe values and MC_*/IMU_* inner-loop gains by PX4 name."""
    values = {name: getattr(vehicle, attr) for name, attr in SIH_FIELDS.items()}
    values.update(zip(SIH_INERTIA, vehicle.inertia_kgm2))
    values.update(vehicle.attitude_control.px4_values())
    return values


def vehicle_with_params(vehicle: VehicleParams, values: Mapping[str, float]) -> VehicleParams:
    """``vehicle`` with SIH_* / MC_* / IMU_* parameters set by their PX4 names; ConfigError names
    an unknown parameter or a value the vehicle cannot take."""
    fields: dict[str, Any] = {}
    gains: dict[str, float] = {}
    inertia = list(vehicle.inertia_kgm2)
    for name, value in values.items():
        if name in SIH_FIELDS:
            fields[SIH_FIELDS[name]] = float(value)
        elif name in SIH_INERTIA:
            inertia[SIH_INERTIA.index(name)] = float(value)
        elif name in INNER_LOOP_PARAM_RANGES:
            gains[name.lower()] = float(value)
        else:
            raise ConfigError(f"{name}: not an airframe or inner-loop parameter")
    try:
        attitude = dataclasses.replace(vehicle.attitude_control, **gains)
        return dataclasses.replace(vehicle, inertia_kgm2=tuple(inertia),
                                   attitude_control=attitude, **fields)
    except ConfigError as exc:
        names = {v: k for k, v in SIH_FIELDS.items()}
        names.update({f"inertia_kgm2[{a}]": n for a, n in zip("xyz", SIH_INERTIA)})
        field_name = str(exc).split(":")[0]
        px4 = names.get(field_name) or (field_name.upper() if field_name.startswith(("mc_", "imu_"))
                                        else field_name)
        raise ConfigError(f"{px4}: {str(exc).split(': ', 1)[-1]}") from None


def vehicle_from_dict(table: Mapping[str, Any]) -> VehicleParams:
    """VehicleParams from a parsed TOML document; raises ConfigError naming the bad field."""
    return dataclass_from_table(VehicleParams, table)


def load_vehicle(path: str | None = None) -> VehicleParams:
    """Load a vehicle TOML file; ``None`` loads the bundled PX4 SIH quadx."""
    if path is None:
        text = resources.files("sitl_plant").joinpath("vehicles/quadx.toml").read_text()
        where = "quadx.toml"
    else:
        try:
            text = Path(path).read_text()
        except OSError as exc:
            raise ConfigError(f"{path}: cannot read vehicle file ({exc.strerror})") from None
        where = Path(path).name
    return from_toml(text, where, vehicle_from_dict)
