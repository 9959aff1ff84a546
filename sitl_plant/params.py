"""The plant's parameters: PX4 names and types, and their MAVLink wire encoding.

PX4 sends every parameter in PARAM_VALUE's float field. REAL32 values are plain floats; INT32
values travel *byte for byte* (MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE): the four bytes of
the little-endian int32 are reinterpreted as a float, never converted. Parameters are listed
(and indexed) in name order, as PX4 does.
"""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass
from typing import Iterable

from pymavlink.dialects.v20 import common as mavlink

from sitl_plant.vehicle import (INNER_LOOP_PARAM_RANGES, VehicleParams, inner_loop_param_range,
                                px4_params_of)

REAL32 = mavlink.MAV_PARAM_TYPE_REAL32
INT32 = mavlink.MAV_PARAM_TYPE_INT32

_TYPE_NAMES = {REAL32: "REAL32", INT32: "INT32"}


class ParamError(ValueError):
    """A parameter write the plant refuses; the message names the parameter and why."""


@dataclass(frozen=True)
class ParamSpec:
    """One parameter: its PX4 name, MAVLink type, default, limits and meaning."""

    name: str
    """PX4 name, at most 16 characters."""
    param_type: int
    """MAV_PARAM_TYPE_REAL32 or MAV_PARAM_TYPE_INT32."""
    default: float | int
    """Value at boot (after ``--param`` overrides)."""
    description: str
    """What it means, with its unit."""
    min_value: float | None = None
    """Smallest accepted value, inclusive; None = unbounded."""
    max_value: float | None = None
    """Largest accepted value, inclusive; None = unbounded."""
    read_only: bool = False
    """True for values fixed at start (airframe physics, system id): a write is refused."""

    def __post_init__(self) -> None:
        if not 0 < len(self.name) <= 16:
            raise ValueError(f"parameter name {self.name!r}: must have 1 to 16 characters")
        if self.param_type not in _TYPE_NAMES:
            raise ValueError(f"{self.name}: unsupported parameter type {self.param_type}")

    @property
    def type_name(self) -> str:
        """``REAL32`` or ``INT32``."""
        return _TYPE_NAMES[self.param_type]


def encode_wire_value(param_type: int, value: float | int) -> float:
    """The float that carries ``value`` in PARAM_VALUE / PARAM_SET (bytewise for INT32)."""
    if param_type == INT32:
        return struct.unpack("<f", struct.pack("<i", int(value)))[0]
    return float(value)


def decode_wire_value(param_type: int, wire_value: float) -> float | int:
    """The value a PARAM_SET float carries for a parameter of ``param_type`` (bytewise for INT32).

    Raises ParamError if the float cannot carry a value of that type (a float NaN or infinity
    for REAL32).
    """
    if param_type == INT32:
        # Python floats are doubles: packing back to 4 bytes restores the sender's bytes exactly
        # (except signalling-NaN bit patterns, which no PX4 INT32 parameter uses).
        return struct.unpack("<i", struct.pack("<f", wire_value))[0]
    if not math.isfinite(wire_value):
        raise ParamError(f"value {wire_value} is not finite")
    return float(wire_value)


class ParamStore:
    """The parameter table: values by name and by index, validated writes."""

    def __init__(self, specs: Iterable[ParamSpec]) -> None:
        ordered = sorted(specs, key=lambda spec: spec.name)
        names = [spec.name for spec in ordered]
        if len(set(names)) != len(names):
            raise ValueError("duplicate parameter names")
        self._specs = {spec.name: spec for spec in ordered}
        self._names = names
        self._index = {name: i for i, name in enumerate(names)}
        self._values: dict[str, float | int] = {}
        for spec in ordered:
            self._values[spec.name] = self._checked(spec, spec.default)

    def __len__(self) -> int:
        return len(self._names)

    def __contains__(self, name: object) -> bool:
        return name in self._specs

    @property
    def names(self) -> list[str]:
        """Parameter names in index order."""
        return list(self._names)

    def spec(self, name: str) -> ParamSpec:
        """The spec of ``name``; KeyError if unknown."""
        return self._specs[name]

    def index_of(self, name: str) -> int:
        """PARAM_VALUE.param_index of ``name``."""
        return self._index[name]

    def name_at(self, index: int) -> str | None:
        """The name at ``index``, or None if out of range."""
        if 0 <= index < len(self._names):
            return self._names[index]
        return None

    def get(self, name: str) -> float | int:
        """Current value (int for INT32, float for REAL32)."""
        return self._values[name]

    def set(self, name: str, value: float | int, *, force: bool = False) -> float | int:
        """Validate and store ``value``; return the stored value.

        ``force`` bypasses the read-only flag (used for ``--param`` at start). Raises ParamError
        naming the parameter if the value is out of range, not finite or read-only.
        """
        spec = self._specs.get(name)
        if spec is None:
            raise ParamError(f"{name}: no such parameter")
        if spec.read_only and not force:
            raise ParamError(f"{name}: read-only (set it at start with --param or the vehicle file)")
        self._values[name] = self._checked(spec, value)
        return self._values[name]

    def wire_value(self, name: str) -> float:
        """The float PARAM_VALUE carries for ``name``."""
        spec = self._specs[name]
        return encode_wire_value(spec.param_type, self._values[name])

    @staticmethod
    def _checked(spec: ParamSpec, value: float | int) -> float | int:
        if spec.param_type == INT32:
            if isinstance(value, float) and not value.is_integer():
                raise ParamError(f"{spec.name}: INT32 parameter needs an integer, got {value}")
            value = int(value)
            if not -(2**31) <= value < 2**31:
                raise ParamError(f"{spec.name}: {value} does not fit in INT32")
        else:
            value = float(value)
            if not math.isfinite(value):
                raise ParamError(f"{spec.name}: value {value} is not finite")
        # REAL32 values travel as float32: compare value and bounds as float32, as PX4 does
        f32 = (lambda v: v) if spec.param_type == INT32 else _float32
        if spec.min_value is not None and f32(value) < f32(spec.min_value):
            raise ParamError(f"{spec.name}: {value} is below the minimum {spec.min_value}")
        if spec.max_value is not None and f32(value) > f32(spec.max_value):
            raise ParamError(f"{spec.name}: {value} is above the maximum {spec.max_value}")
        return value


def _float32(value: float) -> float:
    return struct.unpack("<f", struct.pack("<f", value))[0]


def parameter_specs(vehicle: VehicleParams, instance: int, scenario_names: list[str]) -> list[ParamSpec]:
    """The plant's parameter table: PX4 names and types, SIH physics, ArduPilot-style wind."""
    scenario_max = max(len(scenario_names) - 1, -1)
    return airframe_specs(vehicle) + [
        ParamSpec("MAV_SYS_ID", INT32, instance + 1, "MAVLink system id (takes effect at start)",
                  1, 250, read_only=True),
        ParamSpec("MAV_TYPE", INT32, mavlink.MAV_TYPE_QUADROTOR, "MAVLink vehicle type",
                  read_only=True),
        ParamSpec("SYS_AUTOSTART", INT32, 10040, "Airframe: SIH quadx", read_only=True),
        ParamSpec("MPC_THR_HOVER", REAL32, round(vehicle.hover_thrust_norm, 6),
                  "Hover thrust, normalised 0..1 (the plant's true value at start)", 0.1, 0.8),
        ParamSpec("MPC_LAND_SPEED", REAL32, vehicle.position_control.land_speed_mps,
                  "Landing descent speed, m/s (the plant's)", read_only=True),
        ParamSpec("MPC_TKO_SPEED", REAL32, vehicle.position_control.takeoff_speed_mps,
                  "Take-off climb speed, m/s (the plant's)", read_only=True),
        ParamSpec("MIS_TAKEOFF_ALT", REAL32, 2.5, "Take-off height above home, m", 0.0, 100.0),
        ParamSpec("COM_OF_LOSS_T", REAL32, 1.0, "Offboard signal loss timeout, s", 0.0, 60.0),
        ParamSpec("COM_OBL_RC_ACT", INT32, 0,
                  "Offboard loss action: 0 position, 1 altitude, 2 manual, 3 return, 4 land, "
                  "5 hold, 6 terminate, 7 disarm", 0, 7),
        ParamSpec("COM_RC_IN_MODE", INT32, 3,
                  "Manual control input source (no RC exists in this plant)", 0, 4),
        ParamSpec("MAV_SIGN_CFG", INT32, 0,
                  "MAVLink signing (needs --signing-key-file): 0 optional, 1 required except on "
                  "USB, 2 always required (the plant's links are UDP: 1 = 2)", 0, 2),
        ParamSpec("SYS_FAILURE_EN", INT32, 0,
                  "Failure injection: 1 accepts MAV_CMD_INJECT_FAILURE, 0 denies it", 0, 1),
        ParamSpec("COM_DISARM_LAND", REAL32, 2.0,
                  "Auto-disarm this long after landing, s (<= 0: never)", -1.0, 20.0),
        ParamSpec("COM_DISARM_PRFLT", REAL32, 10.0,
                  "Auto-disarm if armed this long without taking off, s (<= 0: never)", -1.0, 60.0),
        ParamSpec("COM_SPOOLUP_TIME", REAL32, 1.0,
                  "Motor spool-up after arming, s (the preflight auto-disarm counts after it)",
                  0.0, 30.0),
        ParamSpec("SIM_WIND_SPD", REAL32, 0.0, "Steady wind speed, m/s (N if SIM_WIND_ACTS=1)",
                  0.0, 50.0),
        ParamSpec("SIM_WIND_DIR", REAL32, 0.0,
                  "Direction the wind comes from, deg clockwise from north", -360.0, 360.0),
        ParamSpec("SIM_WIND_TURB", REAL32, 0.0, "Dryden turbulence sigma, m/s", 0.0, 20.0),
        ParamSpec("SIM_GUST_SPD", REAL32, 0.0, "Square gust amplitude, m/s (N if force)",
                  0.0, 50.0),
        ParamSpec("SIM_GUST_START", REAL32, 0.0, "Gust start, s of simulated time", 0.0, None),
        ParamSpec("SIM_GUST_END", REAL32, 0.0, "Gust end, s of simulated time", 0.0, None),
        ParamSpec("SIM_WIND_ACTS", INT32, 0, "Wind acts as 0 air velocity (drag) or 1 force",
                  0, 1),
        ParamSpec("SIM_WIND_SCEN", INT32, -1,
                  "Bundled scenario index (sorted names, see docs; its wind times "
                  "--wind-scale); -1 = from SIM_WIND_* or --scenario", -1, scenario_max),
    ]


AIRFRAME_DESCRIPTIONS = {
    "SIH_MASS": "Vehicle mass, kg", "SIH_IXX": "Inertia about x, kg m^2",
    "SIH_IYY": "Inertia about y, kg m^2", "SIH_IZZ": "Inertia about z, kg m^2",
    "SIH_T_MAX": "Max thrust per rotor, N", "SIH_Q_MAX": "Max torque per rotor, N m",
    "SIH_L_ROLL": "Roll arm length, m", "SIH_L_PITCH": "Pitch arm length, m",
    "SIH_KDV": "Linear drag, N/(m/s)", "SIH_KDW": "Rotational drag, N m/(rad/s)",
    "SIH_T_TAU": "Motor time constant, s",
    "MC_ROLL_P": "Roll attitude P, (rad/s)/rad", "MC_PITCH_P": "Pitch attitude P, (rad/s)/rad",
    "MC_YAW_P": "Yaw attitude P, (rad/s)/rad", "MC_YAW_WEIGHT": "Yaw weight of the attitude error",
    "MC_ROLLRATE_MAX": "Max roll rate setpoint, deg/s",
    "MC_PITCHRATE_MAX": "Max pitch rate setpoint, deg/s",
    "MC_YAWRATE_MAX": "Max yaw rate setpoint, deg/s",
    "MC_YAW_TQ_CUTOFF": "Yaw torque low-pass cut-off, Hz (0: off)",
    "IMU_GYRO_CUTOFF": "Gyro low-pass cut-off, Hz (0: off)",
    "IMU_DGYRO_CUTOFF": "Gyro derivative (D term) low-pass cut-off, Hz (0: off)",
}
_RATE_TERMS = {"P": "P", "I": "I", "D": "D", "FF": "feed-forward", "K": "gain K (scales P, I, D)"}
for _axis, _short in (("ROLL", "RR"), ("PITCH", "PR"), ("YAW", "YR")):
    for _term, _what in _RATE_TERMS.items():
        AIRFRAME_DESCRIPTIONS[f"MC_{_axis}RATE_{_term}"] = (
            f"{_axis.capitalize()} rate {_what}, normalised torque per rad/s")
    AIRFRAME_DESCRIPTIONS[f"MC_{_short}_INT_LIM"] = (
        f"{_axis.capitalize()} rate integrator limit, normalised torque")


def airframe_specs(vehicle: VehicleParams) -> list[ParamSpec]:
    """SIH_* airframe values (set at start) and MC_* / IMU_* inner-loop gains (live, PX4's
    ranges), with the vehicle's values as defaults."""
    specs = []
    for name, value in px4_params_of(vehicle).items():
        if name.startswith("SIH_"):
            specs.append(ParamSpec(name, REAL32, float(value), AIRFRAME_DESCRIPTIONS[name],
                                   0.0, None, read_only=True))
        else:
            low, high = inner_loop_param_range(name)
            specs.append(ParamSpec(name, REAL32, float(value), AIRFRAME_DESCRIPTIONS[name],
                                   low, high))
    return specs


#: Parameters whose change gives the plant new inner-loop gains at once.
INNER_LOOP_PARAMS = frozenset(INNER_LOOP_PARAM_RANGES)
#: Parameters of the vehicle itself, settable at start (``--param``) before the plant is built.
VEHICLE_PARAMS = frozenset(AIRFRAME_DESCRIPTIONS)

#: Parameters whose change rebuilds the wind from SIM_WIND_* at once.
WIND_PARAMS = frozenset({"SIM_WIND_SPD", "SIM_WIND_DIR", "SIM_WIND_TURB", "SIM_GUST_SPD",
                         "SIM_GUST_START", "SIM_GUST_END", "SIM_WIND_ACTS"})


def parse_param_assignment(text: str) -> tuple[str, str]:
    """Split a ``NAME=VALUE`` command-line assignment; ValueError with the text if malformed."""
    name, sep, value = text.partition("=")
    if not sep or not name.strip() or not value.strip():
        raise ValueError(f"--param {text!r}: expected NAME=VALUE")
    return name.strip().upper(), value.strip()


def coerce_param_text(spec: ParamSpec, text: str) -> float | int:
    """Turn command-line text into a value of the parameter's type; ParamError if it does not parse."""
    try:
        if spec.param_type == INT32:
            return int(text, 0)
        return float(text)
    except ValueError:
        raise ParamError(f"{spec.name}: cannot read {text!r} as {spec.type_name}") from None
