"""Controller tuning: one frozen dataclass, loaded from TOML profiles.

A tuning file has the tables ``[vehicle]``, ``[model]``, ``[mpc]``, ``[limits]``, ``[observer]``,
``[solver]`` and ``[pid]``; every key is a field of :class:`Tuning` (units in the name). Missing
keys keep the defaults of :class:`Tuning`, which are exactly ``profiles/default.toml``. Errors name
the field as ``table.key``.
"""

from __future__ import annotations

import dataclasses
import functools
import math
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np

from companion.control.model import GRAVITY_MPS2
from companion.control.user_files import InputFileError, parse_toml, read_text

PROFILE_NAMES = ("default", "paper")
TERMINAL_SET_MODES = ("hard", "soft", "none")
DISCRETISATIONS = ("euler", "zoh")


def _read_only(array: np.ndarray) -> np.ndarray:
    array.flags.writeable = False
    return array


class TuningError(ValueError):
    """A tuning value is wrong; the message starts with ``table.key:``."""


def _diag(*values: float) -> tuple[tuple[float, ...], ...]:
    n = len(values)
    return tuple(tuple(float(values[i]) if i == j else 0.0 for j in range(n)) for i in range(n))


@dataclass(frozen=True)
class Tuning:
    """Everything the controllers need. Frames: NED; inputs ``(roll_rad, pitch_rad, dc_n)``."""

    # [vehicle]
    mass_kg: float = 1.0
    """Vehicle mass (kg)."""
    rotor_count: int = 4
    """Number of rotors."""
    rotor_thrust_max_n: float = 5.0
    """Maximum thrust of one rotor (N)."""
    thrust_usable_fraction: float = 0.8
    """Fraction of the rotors' total maximum thrust the position controller may ask for; the
    rest is headroom for the attitude loop (a saturated mixer sacrifices collective thrust)."""

    # [model]
    ts_s: float = 0.1
    """Prediction step of the MPC (s); the paper's Ts."""
    control_dt_s: float = 0.05
    """Period at which ``Controller.step`` is called (s); observers are discretised with it."""
    discretisation: str = "zoh"
    """``"euler"`` (the paper) or ``"zoh"`` (exact zero-order hold)."""
    latency_s: float = 0.1
    """Delay from the measured state to the attitude setpoint taking effect (s): telemetry age
    plus the inner loop's lag. The MPC and the LQR predict the measured state forward by it
    (exact model, last applied input, disturbance estimate) before deciding; 0 is the paper's
    ideal attitude loop. Over a real link, 0 makes the default costs limit-cycle."""
    thrust_latency_s: float = 0.0
    """Delay from the measured state to the thrust setpoint taking effect (s): telemetry age
    plus the thrust's own dead time, which has no attitude loop in it. The thrust setpoints
    sent within it are replayed when the state is carried over ``latency_s``; 0 carries the
    last one sent throughout. `companion identify` fits it from its thrust steps."""
    attitude_time_constant_s: float = 0.15
    """First-order time constant of the vehicle's roll and pitch following their setpoints (s),
    after ``latency_s``. > 0 adds roll and pitch to the MPC's state (an 8-state model, exact
    zero-order hold whatever ``discretisation`` says), with the DARE terminal cost and the
    terminal set computed for it; 0 is the paper's 6-state model (attitude at once). The
    default, with ``latency_s`` = 0.1, is the first-order-plus-delay fit of PX4 SITL's recorded
    attitude steps (L 0.095-0.098 s, tau 0.153-0.155 s over three runs, docs/control.md)."""

    # [mpc]
    horizon_steps: int = 20
    """Prediction horizon N (steps of ``ts_s``)."""
    state_cost_q: tuple[tuple[float, ...], ...] = _diag(60.0, 60.0, 60.0, 2.0, 2.0, 2.0)
    """Stage cost Q on ``x - x_ref`` (1/m^2 on positions, s^2/m^2 on velocities), 6x6 PSD."""
    input_cost_r: tuple[tuple[float, ...], ...] = _diag(1.0, 1.0, 0.1)
    """Stage cost R on ``u - u_s`` (1/rad^2 on angles, 1/N^2 on dc), 3x3 PD."""
    input_change_cost_s: tuple[tuple[float, ...], ...] = _diag(2.0, 2.0, 0.02)
    """Cost S on the change between consecutive moves, ``u_k - u_{k-1}`` (``u_{-1}`` the input
    sent; units as R), 3x3 PSD; 0 = none (the paper). The terminal cost then carries S along
    the LQR law, so it stays the exact cost-to-go of the terminal controller."""
    terminal_set: str = "hard"
    """Terminal constraint x_N in O_inf: ``"hard"``, ``"soft"`` (exact-penalty slack) or ``"none"``."""
    state_slack_penalty: float = 1.0e4
    """Exact-penalty weight on the largest state-constraint violation of each stage (per m or m/s)."""
    terminal_slack_penalty: float = 1.0e4
    """Exact-penalty weight on the terminal-set violation when ``terminal_set = "soft"``."""
    reference_distance_max_m: float = 2.0
    """Reference rows farther than this from the current position (per axis, m) are pulled in
    to this distance (a "carrot"), so far waypoints neither make the QP ill-conditioned nor
    overpower the velocity bound; ``inf`` disables it."""

    # [limits]
    pos_abs_max_m: float = 1000.0
    """|pos_n|, |pos_e|, |pos_d| bound (m), soft."""
    vel_abs_max_mps: float = 2.0
    """|vel| bound per axis (m/s), soft."""
    tilt_abs_max_deg: float = 30.0
    """|roll|, |pitch| input bound (deg), hard. The inputs are the linear model's: horizontal
    acceleration / g per axis, flown through the thrust vector (companion.control.setpoint), so
    30 deg bounds each axis to 0.52 g, a tilt of 27.6 deg on one axis and 36.5 on both."""
    dc_abs_max_n: float = 50.0
    """|dc| bound (N), hard, intersected with what the rotors can do."""
    tilt_rate_max_degps: float = 200.0
    """Input-rate bound on roll and pitch (deg/s), hard."""
    dc_rate_max_nps: float = 40.0
    """Input-rate bound on dc (N/s), hard."""

    # [observer]
    observer_pos_noise_m: float = 0.02
    """Position measurement noise std (m)."""
    observer_vel_noise_mps: float = 0.05
    """Velocity measurement noise std (m/s)."""
    observer_accel_noise_mps2: float = 0.2
    """Unmodelled acceleration noise std entering the velocity (m/s^2)."""
    observer_disturbance_rate_mps3: float = 0.2
    """Random-walk rate of the acceleration disturbance (m/s^3, std per sqrt(s))."""

    # [solver]
    time_budget_s: float = 0.02
    """OSQP wall-time budget per step (s); beyond it the saturated LQR law is used."""
    osqp_eps_abs: float = 1.0e-4
    """OSQP absolute tolerance."""
    osqp_eps_rel: float = 1.0e-3
    """OSQP relative tolerance."""
    osqp_rho: float = 3.0e-3
    """OSQP's ADMM step size rho at the start of every solve; OSQP adapts it only within a solve
    that runs past 100 iterations (docs/bench-control.md)."""
    osqp_max_iter: int = 4000
    """OSQP iteration cap."""
    osqp_polish: bool = False
    """OSQP solution polishing."""
    osqp_check_termination: int = 5
    """OSQP convergence check interval (iterations)."""

    # [pid] PX4 mc_pos_control defaults
    pid_xy_pos_p_per_s: float = 0.95
    """MPC_XY_P: horizontal velocity setpoint per position error (1/s)."""
    pid_xy_vel_p_per_s: float = 1.8
    """MPC_XY_VEL_P_ACC: horizontal acceleration per velocity error (1/s)."""
    pid_xy_vel_i_per_s2: float = 0.4
    """MPC_XY_VEL_I_ACC: horizontal acceleration per integrated velocity error (1/s^2)."""
    pid_xy_vel_d: float = 0.2
    """MPC_XY_VEL_D_ACC: horizontal acceleration per acceleration (dimensionless)."""
    pid_z_pos_p_per_s: float = 1.0
    """MPC_Z_P: vertical velocity setpoint per position error (1/s)."""
    pid_z_vel_p_per_s: float = 4.0
    """MPC_Z_VEL_P_ACC (1/s)."""
    pid_z_vel_i_per_s2: float = 2.0
    """MPC_Z_VEL_I_ACC (1/s^2)."""
    pid_z_vel_d: float = 0.0
    """MPC_Z_VEL_D_ACC (dimensionless)."""
    pid_vel_deriv_lp_hz: float = 5.0
    """MPC_VELD_LP: cutoff of the first-order low-pass (PX4's AlphaFilter) on the velocity's
    finite difference that the D terms act on (Hz); 0 = unfiltered."""
    pid_tilt_max_deg: float = 45.0
    """MPC_TILTMAX_AIR (deg); the output is also clipped to ``tilt_abs_max_deg`` per axis."""
    pid_xy_vel_max_mps: float = 12.0
    """MPC_XY_VEL_MAX (m/s)."""
    pid_z_vel_max_up_mps: float = 3.0
    """MPC_Z_VEL_MAX_UP (m/s)."""
    pid_z_vel_max_down_mps: float = 1.5
    """MPC_Z_VEL_MAX_DN (m/s)."""
    pid_preview_s: float = 0.5
    """How far ahead ``pid-preview`` takes its setpoint in the reference preview, s (about the
    lead the MPC shows on the paper's step; at most the preview's length)."""

    def __post_init__(self) -> None:
        _validate(self)

    # Derived quantities (computed once; arrays read-only, they are shared) ----------------
    @functools.cached_property
    def q(self) -> np.ndarray:
        """Q as a (6, 6) array."""
        return _read_only(np.array(self.state_cost_q, dtype=float))

    @functools.cached_property
    def r(self) -> np.ndarray:
        """R as a (3, 3) array."""
        return _read_only(np.array(self.input_cost_r, dtype=float))

    @functools.cached_property
    def s(self) -> np.ndarray:
        """S as a (3, 3) array."""
        return _read_only(np.array(self.input_change_cost_s, dtype=float))

    @functools.cached_property
    def weight_n(self) -> float:
        """m * g (N)."""
        return self.mass_kg * GRAVITY_MPS2

    @functools.cached_property
    def thrust_usable_n(self) -> float:
        """Total thrust the position controller may use, ``fraction * n * T_max`` (N)."""
        return self.thrust_usable_fraction * self.rotor_count * self.rotor_thrust_max_n

    @functools.cached_property
    def model_hover_thrust_norm(self) -> float:
        """Hover thrust implied by the vehicle fields, m g / (n T_max); PX4 calls it MPC_THR_HOVER."""
        return self.weight_n / (self.rotor_count * self.rotor_thrust_max_n)

    @functools.cached_property
    def u_min(self) -> np.ndarray:
        """Lower input bounds (roll_rad, pitch_rad, dc_n)."""
        tilt = math.radians(self.tilt_abs_max_deg)
        return _read_only(np.array([-tilt, -tilt, max(-self.dc_abs_max_n, -self.weight_n)]))

    @functools.cached_property
    def u_max(self) -> np.ndarray:
        """Upper input bounds (roll_rad, pitch_rad, dc_n)."""
        tilt = math.radians(self.tilt_abs_max_deg)
        return _read_only(np.array([tilt, tilt, min(self.dc_abs_max_n, self.thrust_usable_n - self.weight_n)]))

    @functools.cached_property
    def thrust_tilt_coupling_n_per_rad(self) -> float:
        """Slope ``a`` of the coupling ``dc + a (|roll| + |pitch|) <= T_usable - m g`` (N/rad).

        The rotors' total thrust, through the thrust vector (companion.control.setpoint)
        ``sqrt((m g roll)^2 + (m g pitch)^2 + (m g + dc)^2)``, must not exceed ``T_usable``; the
        chord through zero tilt and one axis at ``tilt_abs_max_deg`` lies below that concave
        limit everywhere in the tilt box for any vehicle with ``T_usable`` above about 1.09 m g
        (at 30 deg), so these four half-spaces are a safe linear inner approximation of what the
        vehicle can do."""
        tilt = math.radians(self.tilt_abs_max_deg)
        return self.thrust_usable_n * (1.0 - math.cos(tilt)) / tilt

    @functools.cached_property
    def input_polytope(self) -> tuple[np.ndarray, np.ndarray]:
        """``(G, g)``: the thrust/tilt coupling rows ``G u <= g`` on top of the input box."""
        a = self.thrust_tilt_coupling_n_per_rad
        g_mat = np.array([[sr * a, sp * a, 1.0] for sr in (1.0, -1.0) for sp in (1.0, -1.0)])
        return _read_only(g_mat), _read_only(np.full(4, self.thrust_usable_n - self.weight_n))

    @functools.cached_property
    def u_rate_max_per_s(self) -> np.ndarray:
        """Input-rate bounds (rad/s, rad/s, N/s)."""
        tilt_rate = math.radians(self.tilt_rate_max_degps)
        return _read_only(np.array([tilt_rate, tilt_rate, self.dc_rate_max_nps]))

    @functools.cached_property
    def x_max(self) -> np.ndarray:
        """State bounds |x| <= x_max (m, m/s)."""
        return _read_only(np.array([self.pos_abs_max_m] * 3 + [self.vel_abs_max_mps] * 3))


# Which TOML table each field lives in.
_TABLES: dict[str, tuple[str, ...]] = {
    "vehicle": ("mass_kg", "rotor_count", "rotor_thrust_max_n", "thrust_usable_fraction"),
    "model": ("ts_s", "control_dt_s", "discretisation", "latency_s", "thrust_latency_s",
              "attitude_time_constant_s"),
    "mpc": ("horizon_steps", "state_cost_q", "input_cost_r", "input_change_cost_s", "terminal_set",
            "state_slack_penalty", "terminal_slack_penalty", "reference_distance_max_m"),
    "limits": ("pos_abs_max_m", "vel_abs_max_mps", "tilt_abs_max_deg", "dc_abs_max_n",
               "tilt_rate_max_degps", "dc_rate_max_nps"),
    "observer": ("observer_pos_noise_m", "observer_vel_noise_mps", "observer_accel_noise_mps2",
                 "observer_disturbance_rate_mps3"),
    "solver": ("time_budget_s", "osqp_eps_abs", "osqp_eps_rel", "osqp_rho", "osqp_max_iter",
               "osqp_polish", "osqp_check_termination"),
    "pid": tuple(f.name for f in dataclasses.fields(Tuning) if f.name.startswith("pid_")),
}
_TABLE_OF = {name: table for table, names in _TABLES.items() for name in names}
assert set(_TABLE_OF) == {f.name for f in dataclasses.fields(Tuning)}


def field_path(name: str) -> str:
    """``table.key`` of a Tuning field, as it is spelled in TOML."""
    return f"{_TABLE_OF[name]}.{name}"


def _fail(name: str, message: str) -> TuningError:
    return TuningError(f"{field_path(name)}: {message}")


def _validate(t: Tuning) -> None:
    if not (isinstance(t.reference_distance_max_m, (int, float)) and t.reference_distance_max_m > 0):
        raise _fail("reference_distance_max_m", f"must be > 0 (inf disables), got {t.reference_distance_max_m!r}")
    positive = ("mass_kg", "rotor_thrust_max_n", "ts_s", "control_dt_s", "state_slack_penalty",
                "terminal_slack_penalty", "pos_abs_max_m", "vel_abs_max_mps", "tilt_abs_max_deg",
                "dc_abs_max_n", "tilt_rate_max_degps", "dc_rate_max_nps", "observer_pos_noise_m",
                "observer_vel_noise_mps", "observer_accel_noise_mps2",
                "observer_disturbance_rate_mps3", "time_budget_s", "osqp_eps_abs", "osqp_eps_rel",
                "osqp_rho", "pid_xy_vel_p_per_s", "pid_tilt_max_deg", "pid_xy_vel_max_mps",
                "pid_z_vel_max_up_mps", "pid_z_vel_max_down_mps")
    non_negative = ("latency_s", "thrust_latency_s", "attitude_time_constant_s", "pid_xy_pos_p_per_s", "pid_xy_vel_i_per_s2",
                    "pid_xy_vel_d", "pid_z_pos_p_per_s", "pid_z_vel_p_per_s",
                    "pid_z_vel_i_per_s2", "pid_z_vel_d", "pid_vel_deriv_lp_hz", "pid_preview_s")
    for name in positive + non_negative:
        value = getattr(t, name)
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
            raise _fail(name, f"expected a finite number, got {value!r}")
        if name in positive and not value > 0:
            raise _fail(name, f"must be > 0, got {value!r}")
        if value < 0:
            raise _fail(name, f"must be >= 0, got {value!r}")
    for name, lowest, highest in (("rotor_count", 1, 16), ("horizon_steps", 1, 200),
                                  ("osqp_max_iter", 1, 10_000_000),
                                  ("osqp_check_termination", 0, 100_000)):
        value = getattr(t, name)
        if isinstance(value, bool) or not isinstance(value, int):
            raise _fail(name, f"expected an integer, got {value!r}")
        if value < lowest:
            raise _fail(name, f"must be >= {lowest}, got {value}")
        if value > highest:
            raise _fail(name, f"must be <= {highest}, got {value}")
    for name, lowest in (("control_dt_s", 0.001), ("ts_s", 0.001)):
        if getattr(t, name) < lowest:   # faster than 1 kHz: no vehicle link carries it
            raise _fail(name, f"must be >= {lowest:g} s, got {getattr(t, name)!r}")
    if not isinstance(t.osqp_polish, bool):
        raise _fail("osqp_polish", f"expected true or false, got {t.osqp_polish!r}")
    if t.terminal_set not in TERMINAL_SET_MODES:
        raise _fail("terminal_set", f"expected one of {TERMINAL_SET_MODES}, got {t.terminal_set!r}")
    if t.discretisation not in DISCRETISATIONS:
        raise _fail("discretisation", f"expected one of {DISCRETISATIONS}, got {t.discretisation!r}")
    if t.tilt_abs_max_deg >= 90.0:
        raise _fail("tilt_abs_max_deg", f"must be < 90, got {t.tilt_abs_max_deg}")
    if not 0.0 < t.thrust_usable_fraction <= 1.0:
        raise _fail("thrust_usable_fraction", f"must be in (0, 1], got {t.thrust_usable_fraction!r}")
    if t.thrust_usable_n <= t.weight_n:
        raise _fail("rotor_thrust_max_n", f"{t.thrust_usable_fraction:g} x {t.rotor_count} x "
                    f"{t.rotor_thrust_max_n} N cannot lift {t.mass_kg} kg ({t.weight_n:.2f} N)")
    _check_cost("state_cost_q", t.state_cost_q, 6, definite=False)
    _check_cost("input_cost_r", t.input_cost_r, 3, definite=True)
    _check_cost("input_change_cost_s", t.input_change_cost_s, 3, definite=False)


def _check_cost(name: str, value: Any, n: int, *, definite: bool) -> None:
    try:
        m = np.array(value, dtype=float)
    except (TypeError, ValueError):
        raise _fail(name, f"expected a {n}x{n} matrix of numbers, got {value!r}") from None
    if m.shape != (n, n) or not np.all(np.isfinite(m)):
        raise _fail(name, f"expected a finite {n}x{n} matrix, got shape {m.shape}")
    if not np.allclose(m, m.T, rtol=0.0, atol=1e-12 * max(1.0, np.abs(m).max())):
        raise _fail(name, "must be symmetric")
    eig_min = float(np.linalg.eigvalsh(m).min())
    tol = 1e-12 * max(1.0, np.abs(m).max())
    if definite and eig_min <= tol:
        raise _fail(name, f"must be positive definite (smallest eigenvalue {eig_min:.3g})")
    if eig_min < -tol:
        raise _fail(name, f"must be positive semidefinite (smallest eigenvalue {eig_min:.3g})")


def _as_matrix(name: str, value: Any, n: int) -> tuple[tuple[float, ...], ...]:
    """A TOML list of n numbers (the diagonal) or n lists of n numbers (the matrix)."""
    if isinstance(value, list) and len(value) == n and all(
            isinstance(v, (int, float)) and not isinstance(v, bool) for v in value):
        return _diag(*value)
    if isinstance(value, list) and all(isinstance(row, list) for row in value):
        try:
            return tuple(tuple(float(v) for v in row) for row in value)
        except (TypeError, ValueError):
            pass
    raise _fail(name, f"expected a list of {n} numbers (diagonal) or a {n}x{n} list of lists")


def tuning_from_dict(d: dict[str, Any], base: Tuning | None = None) -> Tuning:
    """Build a Tuning from TOML tables (``{"mpc": {"horizon_steps": 5}, ...}``) over ``base``.

    Raises :class:`TuningError` ``"table.key: what is wrong"`` for unknown tables or keys, wrong
    types and invalid values.
    """
    if not isinstance(d, dict):
        raise TuningError(f"tuning: expected tables, got {type(d).__name__}")
    values: dict[str, Any] = {}
    for table, entries in d.items():
        if table not in _TABLES:
            raise TuningError(f"{table}: unknown table (expected one of {', '.join(_TABLES)})")
        if not isinstance(entries, dict):
            raise TuningError(f"{table}: expected a table, got {type(entries).__name__}")
        for key, value in entries.items():
            if key not in _TABLES[table]:
                hint = f" (it belongs in [{_TABLE_OF[key]}])" if key in _TABLE_OF else ""
                raise TuningError(f"{table}.{key}: unknown field{hint}")
            if key == "state_cost_q":
                value = _as_matrix(key, value, 6)
            elif key in ("input_cost_r", "input_change_cost_s"):
                value = _as_matrix(key, value, 3)
            elif isinstance(value, int) and not isinstance(value, bool) and isinstance(
                    getattr(Tuning, key, None), float):
                value = float(value)
            values[key] = value
    return dataclasses.replace(base or Tuning(), **values)


def tuning_to_dict(t: Tuning) -> dict[str, dict[str, Any]]:
    """The TOML tables of ``t`` (inverse of :func:`tuning_from_dict`)."""
    out: dict[str, dict[str, Any]] = {table: {} for table in _TABLES}
    for f in dataclasses.fields(t):
        value = getattr(t, f.name)
        if isinstance(value, tuple):
            value = [list(row) for row in value]
        out[_TABLE_OF[f.name]][f.name] = value
    return out


def load_tuning(path_or_profile: str) -> Tuning:
    """Load a bundled profile (``"default"``, ``"paper"``) or a TOML file.

    A file may start with ``profile = "paper"`` to override a bundled profile; otherwise it
    overrides the defaults.
    """
    if path_or_profile in PROFILE_NAMES:
        text = resources.files("companion.profiles").joinpath(f"{path_or_profile}.toml").read_text()
        source = f"profile {path_or_profile}"
    else:
        path = Path(path_or_profile)
        if not path.is_file():
            raise TuningError(f"{path_or_profile}: no such tuning file or profile "
                              f"(profiles: {', '.join(PROFILE_NAMES)})")
        source = str(path)
        try:
            text = read_text(path)
        except InputFileError as exc:
            raise TuningError(f"{source}: {exc}") from None
    try:
        data = parse_toml(text)
    except InputFileError as exc:
        raise TuningError(f"{source}: {exc}") from None
    base = None
    if "profile" in data:
        profile = data.pop("profile")
        if profile not in PROFILE_NAMES:
            raise TuningError(f"profile: unknown profile {profile!r} (expected one of {PROFILE_NAMES})")
        base = load_tuning(profile)
    return tuning_from_dict(data, base)
