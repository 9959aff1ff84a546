"""Vehicle parameters: airframe, rotors, drag and the PX4-like controller gains, from TOML.

The bundled ``vehicles/quadx.toml`` holds PX4 SIH's quadx defaults (SIH_MASS, SIH_IXX.., SIH_T_MAX,
SIH_Q_MAX, SIH_L_ROLL/SIH_L_PITCH, SIH_KDV, SIH_KDW, SIH_T_TAU), so a tuning that flies this plant
flies PX4 SITL with SIH. Every field name carries its unit. Bad values raise :class:`ConfigError`
naming the field.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any, Mapping

from sitl_plant.config import (ConfigError, check_fields, check_finite, check_non_negative,
                               check_non_negative_triple, check_positive, check_triple,
                               dataclass_from_table, from_toml)

GRAVITY_MPS2 = 9.80665  # PX4's CONSTANTS_ONE_G


# --- controller gains ------------------------------------------------------------------------------


@dataclass(frozen=True)
class AttitudeControlParams:
    """PX4-like attitude (P on quaternion error) and rate (PID) controller.

    Gains act in angular-acceleration units and are multiplied by the inertia to give torque, so
    they carry over to a vehicle of another size. Triples are (roll, pitch, yaw).
    Defaults place the roll/pitch loop (attitude P, rate P, rate D and the 0.05 s motor lag,
    characteristic τ s³ + (1 + D) s² + P_r s + P_r P_a) at a triple pole at 50 rad/s: a 10° step
    reaches 90 % in about 0.12 s with about 1 % overshoot. Yaw: triple pole at 12 rad/s.
    """

    attitude_p_per_s: tuple[float, float, float] = (16.7, 16.7, 4.0)
    """Attitude error (rad) → rate setpoint (rad/s), as MC_ROLL_P/MC_PITCH_P/MC_YAW_P."""
    yaw_weight: float = 0.4
    """Share of yaw in the attitude error, 0..1 (MC_YAW_WEIGHT): tilt comes first."""
    rate_max_degps: tuple[float, float, float] = (220.0, 220.0, 200.0)
    """Rate setpoint limits, deg/s (MC_ROLLRATE_MAX, MC_PITCHRATE_MAX, MC_YAWRATE_MAX)."""
    rate_p_per_s: tuple[float, float, float] = (375.0, 375.0, 21.6)
    """Rate error (rad/s) → angular acceleration (rad/s²)."""
    rate_i_per_s2: tuple[float, float, float] = (20.0, 20.0, 2.0)
    """Integrated rate error (rad) → angular acceleration (rad/s²)."""
    rate_d: tuple[float, float, float] = (6.5, 6.5, 0.8)
    """Measured angular acceleration (rad/s²) → angular acceleration command, dimensionless."""
    rate_integrator_limit_radps2: tuple[float, float, float] = (20.0, 20.0, 5.0)
    """Bound of the integral term's contribution, rad/s²."""

    def __post_init__(self) -> None:
        check_fields(self, check_non_negative_triple, "attitude_p_per_s", "rate_p_per_s",
                     "rate_i_per_s2", "rate_d", "rate_integrator_limit_radps2")
        check_triple("rate_max_degps", self.rate_max_degps, check_positive)
        check_finite("yaw_weight", self.yaw_weight)
        if not 0.0 <= self.yaw_weight <= 1.0:
            raise ConfigError(f"yaw_weight: must be within [0, 1], got {self.yaw_weight!r}")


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
    arm_length_m: float = 0.2
    """Moment arm of each rotor about the roll and the pitch axis (SIH_L_ROLL, SIH_L_PITCH)."""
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
                     "arm_length_m", "motor_time_constant_s", "gravity_mps2")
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
