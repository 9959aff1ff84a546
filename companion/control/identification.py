"""System identification of the attitude loop, hover thrust and drag from flight records.

Pure: arrays in, fits out (numpy and scipy only). `companion identify`
(``companion.flight.identify``) flies the excitation and records; this module fits and checks.

* Roll and pitch, each: a first-order-plus-delay (FOPDT) response to the attitude setpoint,
  ``tau dy/dt = gain * u(t - L) - y`` (+ a constant trim offset per window), fitted by least
  squares over every recorded window of the axis at once. The setpoint is piecewise constant
  (each sent value holds until the next one), so the model response is exact in closed form,
  linear in (gain, offset) and nonlinear only in (L, tau): variable projection over (L, tau).
* Hover thrust: the median thrust setpoint while the vehicle holds altitude.
* Horizontal linear drag (per unit mass, 1/s), if the data allow: ``dv/dt = a g tan(tilt) - k v
  + b`` in the heading frame, integrated over each window (no differentiation of noisy
  velocities), linear least squares.
* Vertical: the same integrated regression of the vertical velocity on the thrust setpoint,
  over a grid of delays, gives the thrust's delay (the best R²) and the thrust at zero
  acceleration, a second hover thrust estimate.

The vehicle file: ``[model] latency_s, attitude_time_constant_s`` and, if identified,
``thrust_latency_s`` (the tuning fields they set,
`apply_vehicle_model`), and an informational ``[identified]`` table (per-axis values, R²,
hover thrust, drag). `load_vehicle_model` refuses a file whose time constants are missing,
not finite or negative, naming the field.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterable, Sequence

import numpy as np

from companion.control.user_files import InputFileError, parse_toml, read_text
from companion.control.tuning import Tuning, TuningError, tuning_from_dict

R2_MIN = 0.8
"""A fit below this coefficient of determination is refused."""
AXES = ("roll", "pitch")


class IdentificationError(ValueError):
    """A fit or a vehicle file that must not be used; the message names the axis or field."""


# --- the FOPDT model ------------------------------------------------------------------------

def fopdt_response(t_s: np.ndarray, t_sp_s: np.ndarray, u_sp: np.ndarray, delay_s: float,
                   time_constant_s: float) -> np.ndarray:
    """Unit-gain first-order-plus-delay response at times ``t_s`` to the piecewise-constant
    input that takes the value ``u_sp[k]`` from ``t_sp_s[k]`` on (sorted times), starting at
    rest at ``u_sp[0]``: ``x(t) = u_0 + sum_k du_k (1 - exp(-(t - t_k - L) / tau))`` over the
    changes that have taken effect. Exact; ``time_constant_s`` 0 gives the delayed input."""
    t = np.asarray(t_s, dtype=float)
    ts = np.asarray(t_sp_s, dtype=float)
    u = np.asarray(u_sp, dtype=float)
    if ts.ndim != 1 or ts.shape != u.shape or ts.size == 0:
        raise ValueError("t_sp_s and u_sp must be 1-D arrays of the same non-zero length")
    du = np.diff(u)
    keep = du != 0.0
    t_k = ts[1:][keep] + delay_s
    du = du[keep]
    x = np.full(t.shape, u[0], dtype=float)
    if du.size == 0:
        return x
    elapsed = t[:, None] - t_k[None, :]
    if time_constant_s > 0.0:
        with np.errstate(over="ignore"):
            rise = np.where(elapsed > 0.0,
                            -np.expm1(-np.maximum(elapsed, 0.0) / time_constant_s), 0.0)
    else:
        rise = (elapsed >= 0.0).astype(float)
    return x + rise @ du


def fopdt_step(t_s: np.ndarray, delay_s: float, time_constant_s: float) -> np.ndarray:
    """The unit step response of the FOPDT model, step at t = 0."""
    t = np.asarray(t_s, dtype=float)
    if time_constant_s <= 0.0:
        return (t >= delay_s).astype(float)
    return np.where(t > delay_s, -np.expm1(-np.maximum(t - delay_s, 0.0) / time_constant_s), 0.0)


def fopdt_t63_s(delay_s: float, time_constant_s: float) -> float:
    """Time to 63.2 % of a step for the FOPDT model: L + tau."""
    return delay_s + time_constant_s


@dataclass(frozen=True)
class Window:
    """One stretch of measurements of one axis: times (s) and values (deg or rad)."""
    t_s: np.ndarray
    y: np.ndarray


@dataclass(frozen=True)
class FopdtFit:
    delay_s: float
    time_constant_s: float
    gain: float
    offsets: tuple[float, ...]
    """Trim offset of each window (units of y)."""
    r2: float
    """Coefficient of determination over all windows (each centred on its own mean)."""
    rms: float
    """RMS residual (units of y)."""
    samples: int

    @property
    def t63_s(self) -> float:
        return fopdt_t63_s(self.delay_s, self.time_constant_s)

    def predict(self, t_s: np.ndarray, t_sp_s: np.ndarray, u_sp: np.ndarray,
                window: int = 0) -> np.ndarray:
        """The fitted response at ``t_s`` (offset of ``window``)."""
        return self.offsets[window] + self.gain * fopdt_response(
            t_s, t_sp_s, u_sp, self.delay_s, self.time_constant_s)


def _input_history(t_sp_s: np.ndarray, u_sp: np.ndarray, t_from_s: float,
                   t_to_s: float) -> tuple[np.ndarray, np.ndarray]:
    """The setpoints acting over [t_from, t_to]: the one in force at t_from, then the later ones."""
    first = max(int(np.searchsorted(t_sp_s, t_from_s, side="right")) - 1, 0)
    last = int(np.searchsorted(t_sp_s, t_to_s, side="right"))
    return t_sp_s[first:last], u_sp[first:last]


def fit_fopdt(windows: Sequence[Window], t_sp_s: Sequence[float], u_sp: Sequence[float], *,
              lead_s: float = 3.0, delay_bounds_s: tuple[float, float] = (0.0, 0.6),
              tau_bounds_s: tuple[float, float] = (0.005, 2.0)) -> FopdtFit:
    """Least-squares FOPDT fit of the measured ``windows`` of one axis to the setpoints
    (``t_sp_s`` sorted, ``u_sp`` in the units of y): common delay, time constant and gain, an
    offset per window. The response in each window starts from rest ``lead_s`` before it (the
    setpoints recorded in the lead carry the state in)."""
    from scipy.optimize import least_squares

    ts = np.asarray(t_sp_s, dtype=float)
    us = np.asarray(u_sp, dtype=float)
    if ts.ndim != 1 or ts.shape != us.shape or ts.size < 2:
        raise IdentificationError("fit: need at least two setpoints")
    if np.any(np.diff(ts) < 0.0) or not (np.all(np.isfinite(ts)) and np.all(np.isfinite(us))):
        raise IdentificationError("fit: setpoint times must be sorted and values finite")
    data = []
    for w in windows:
        t, y = np.asarray(w.t_s, dtype=float), np.asarray(w.y, dtype=float)
        ok = np.isfinite(t) & np.isfinite(y)
        t, y = t[ok], y[ok]
        if t.size < 5:
            continue
        hist = _input_history(ts, us, t[0] - lead_s, t[-1])
        data.append((t, y, hist))
    if not data:
        raise IdentificationError("fit: no window with enough samples")
    n_win = len(data)
    y_all = np.concatenate([d[1] for d in data])
    centred = np.concatenate([d[1] - d[1].mean() for d in data])
    ss_tot = float(centred @ centred)
    if not ss_tot > 0.0:
        raise IdentificationError("fit: the measurement does not vary")

    def design(delay: float, tau: float) -> np.ndarray:
        cols = np.zeros((y_all.size, 1 + n_win))
        row = 0
        for i, (t, _, (ht, hu)) in enumerate(data):
            cols[row:row + t.size, 0] = fopdt_response(t, ht, hu, delay, tau)
            cols[row:row + t.size, 1 + i] = 1.0
            row += t.size
        return cols

    def solve(p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        a = design(float(p[0]), float(p[1]))
        coef, *_ = np.linalg.lstsq(a, y_all, rcond=None)
        return coef, y_all - a @ coef

    # coarse grid, then refine (the cost is not convex in the delay far from the optimum)
    best, best_cost = None, math.inf
    for delay in np.linspace(delay_bounds_s[0], delay_bounds_s[1], 13):
        for tau in np.geomspace(max(tau_bounds_s[0], 0.01), tau_bounds_s[1], 12):
            _, res = solve(np.array([delay, tau]))
            cost = float(res @ res)
            if cost < best_cost:
                best, best_cost = np.array([delay, tau]), cost
    assert best is not None
    lo = np.array([delay_bounds_s[0], tau_bounds_s[0]])
    hi = np.array([delay_bounds_s[1], tau_bounds_s[1]])
    result = least_squares(lambda p: solve(p)[1], np.clip(best, lo + 1e-9, hi - 1e-9),
                           bounds=(lo, hi), x_scale=np.array([0.05, 0.05]), xtol=1e-10,
                           ftol=1e-12, gtol=1e-12)
    coef, res = solve(result.x)
    ss_res = float(res @ res)
    return FopdtFit(delay_s=float(result.x[0]), time_constant_s=float(result.x[1]),
                    gain=float(coef[0]), offsets=tuple(float(c) for c in coef[1:]),
                    r2=1.0 - ss_res / ss_tot, rms=math.sqrt(ss_res / y_all.size),
                    samples=int(y_all.size))


def check_fit(axis: str, fit: FopdtFit, r2_min: float = R2_MIN) -> None:
    """Refuse a fit that must not be used: IdentificationError naming the axis."""
    if not (math.isfinite(fit.r2) and fit.r2 >= r2_min):
        raise IdentificationError(f"{axis}: fit quality R² {fit.r2:.3f} is below {r2_min:g} "
                                  "(excitation too small, too noisy, or not a first-order "
                                  "attitude loop): nothing written")
    for name, value in (("latency", fit.delay_s), ("time constant", fit.time_constant_s)):
        if not (math.isfinite(value) and value >= 0.0):
            raise IdentificationError(f"{axis}: {name} {value!r} is not a finite value >= 0")
    if not (math.isfinite(fit.gain) and 0.5 <= fit.gain <= 1.5):
        raise IdentificationError(f"{axis}: gain {fit.gain:.3f} from setpoint to attitude is "
                                  "implausible (expected about 1): nothing written")


# --- hover thrust, drag, vertical -----------------------------------------------------------

def hover_thrust(thrust_norm: Iterable[float], vel_down_mps: Iterable[float] | None = None,
                 still_mps: float = 0.15) -> float:
    """The median thrust setpoint over the samples where the vertical speed is below
    ``still_mps`` (all samples if no velocity is given); NaN without samples."""
    thrust = np.asarray(list(thrust_norm), dtype=float)
    if vel_down_mps is not None:
        vel = np.asarray(list(vel_down_mps), dtype=float)
        thrust = thrust[np.abs(vel) < still_mps]
    thrust = thrust[np.isfinite(thrust)]
    return float(np.median(thrust)) if thrust.size else math.nan


@dataclass(frozen=True)
class LinearFit:
    """``dv/dt = gain * input - k v + bias``: gain, k (1/s), per-window biases, R² of the
    velocity changes, and the speed range the data covered (m/s)."""
    gain: float
    k_per_s: float
    biases: tuple[float, ...]
    r2: float
    speed_range_mps: float
    samples: int


def _cumtrapz(t: np.ndarray, f: np.ndarray) -> np.ndarray:
    return np.concatenate([[0.0], np.cumsum(0.5 * (f[1:] + f[:-1]) * np.diff(t))])


def fit_velocity_model(windows: Sequence[tuple[np.ndarray, np.ndarray, np.ndarray]]) -> LinearFit:
    """Least squares of ``v(t) - v(t0) = gain ∫input - k ∫v + bias (t - t0)`` over each window
    ``(t_s, input, v_mps)`` (common gain and k, a bias per window; the input sampled with v)."""
    return _fit_integrated([(np.asarray(t, float), _cumtrapz(np.asarray(t, float),
                                                             np.asarray(x, float)), v)
                            for t, x, v in windows])


def _fit_integrated(windows: Sequence[tuple[np.ndarray, np.ndarray, np.ndarray]]) -> LinearFit:
    """`fit_velocity_model` given ``(t_s, ∫input from t0, v_mps)`` per window."""
    rows, rhs, v_all = [], [], []
    n_win = len(windows)
    for i, (t, int_x, v) in enumerate(windows):
        t, int_x, v = (np.asarray(a, dtype=float) for a in (t, int_x, v))
        if t.size < 5:
            continue
        block = np.zeros((t.size, 2 + n_win))
        block[:, 0] = int_x
        block[:, 1] = -_cumtrapz(t, v)
        block[:, 2 + i] = t - t[0]
        rows.append(block)
        rhs.append(v - v[0])
        v_all.append(v)
    if not rows:
        raise IdentificationError("velocity fit: no window with enough samples")
    a, b = np.vstack(rows), np.concatenate(rhs)
    used = np.any(a != 0.0, axis=0)
    coef = np.zeros(a.shape[1])
    coef[used], *_ = np.linalg.lstsq(a[:, used], b, rcond=None)
    res = b - a @ coef
    centred = np.concatenate([r - r.mean() for r in rhs])
    ss_tot = float(centred @ centred)
    r2 = 1.0 - float(res @ res) / ss_tot if ss_tot > 0.0 else math.nan
    v = np.concatenate(v_all)
    return LinearFit(gain=float(coef[0]), k_per_s=float(coef[1]),
                     biases=tuple(float(c) for c in coef[2:]), r2=r2,
                     speed_range_mps=float(v.max() - v.min()), samples=int(b.size))


THRUST_DELAYS_S = np.round(np.arange(0.0, 0.6001, 0.005), 3)
"""Candidate thrust delays (s) of `fit_delayed_velocity_model`."""


def held_integral(t_sp_s: np.ndarray, values: np.ndarray, t_s: np.ndarray) -> np.ndarray:
    """``∫ u`` from ``t_s[0]`` to each of ``t_s`` of the piecewise-constant setpoint, exact
    (not sampled: a delay shifts it continuously)."""
    t_sp_s, values = np.asarray(t_sp_s, float), np.asarray(values, float)
    cumulative = np.concatenate([[0.0], np.cumsum(values[:-1] * np.diff(t_sp_s))])

    def antiderivative(t: np.ndarray) -> np.ndarray:
        i = np.clip(np.searchsorted(t_sp_s, t, side="right") - 1, 0, len(values) - 1)
        return cumulative[i] + values[i] * (t - t_sp_s[i])

    t_s = np.asarray(t_s, float)
    return antiderivative(t_s) - antiderivative(t_s[:1])


def fit_delayed_velocity_model(t_sp_s: np.ndarray, u_sp: np.ndarray,
                               windows: Sequence[tuple[np.ndarray, np.ndarray]],
                               delays_s: Sequence[float] = THRUST_DELAYS_S
                               ) -> tuple[float, LinearFit]:
    """The delay (s) from the setpoints ``(t_sp_s, u_sp)`` to the velocity windows
    ``(t_s, v_mps)`` that `fit_velocity_model` explains best (highest R²), and that fit."""
    best: tuple[float, LinearFit] | None = None
    for delay in delays_s:
        fit = _fit_integrated([(t, held_integral(t_sp_s + delay, u_sp, t), v)
                               for t, v in windows if len(t)])
        if math.isfinite(fit.r2) and (best is None or fit.r2 > best[1].r2):
            best = (float(delay), fit)
    if best is None:
        raise IdentificationError("velocity fit: no delay explains the data")
    return best


def heading_frame(vel_n: np.ndarray, vel_e: np.ndarray, yaw_rad: np.ndarray
                  ) -> tuple[np.ndarray, np.ndarray]:
    """NED horizontal velocity in the vehicle's heading frame: (forward, right)."""
    c, s = np.cos(yaw_rad), np.sin(yaw_rad)
    return c * vel_n + s * vel_e, -s * vel_n + c * vel_e


def drag_usable(fit: LinearFit, r2_min: float = R2_MIN, speed_min_mps: float = 0.3) -> bool:
    """The drag estimate is worth writing: a good fit over enough speed, a plausible gain."""
    return (math.isfinite(fit.r2) and fit.r2 >= r2_min and fit.speed_range_mps >= speed_min_mps
            and 0.5 <= fit.gain <= 1.5 and math.isfinite(fit.k_per_s) and fit.k_per_s >= 0.0)


# --- the vehicle file -----------------------------------------------------------------------

@dataclass(frozen=True)
class VehicleModel:
    """What `companion fly --vehicle FILE` applies, and what was identified along with it."""
    latency_s: float
    attitude_time_constant_s: float
    identified: dict[str, Any] = field(default_factory=dict)
    """The informational [identified] table (per-axis fits, hover thrust, drag, ...)."""
    source: str = "vehicle model"
    thrust_latency_s: float | None = None
    """The thrust's delay (s); None: not identified (the tuning's stays)."""


def vehicle_model_from_fits(fits: dict[str, FopdtFit], identified: dict[str, Any] | None = None,
                            thrust_latency_s: float | None = None) -> VehicleModel:
    """The model the MPC gets: one latency and one time constant, the mean over the axes
    (the MPC's model has a single attitude lag for roll and pitch)."""
    for axis, fit in fits.items():
        check_fit(axis, fit)
    info: dict[str, Any] = {}
    for axis, fit in fits.items():
        info[f"{axis}_latency_s"] = round(fit.delay_s, 4)
        info[f"{axis}_time_constant_s"] = round(fit.time_constant_s, 4)
        info[f"{axis}_gain"] = round(fit.gain, 4)
        info[f"{axis}_r2"] = round(fit.r2, 4)
    info.update(identified or {})
    latency = float(np.mean([f.delay_s for f in fits.values()]))
    tau = float(np.mean([f.time_constant_s for f in fits.values()]))
    thrust = None if thrust_latency_s is None else round(float(thrust_latency_s), 4)
    return VehicleModel(round(latency, 4), round(tau, 4), info, thrust_latency_s=thrust)


def _toml_value(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, (int, float)):
        if not math.isfinite(value):
            return "nan" if math.isnan(value) else ("inf" if value > 0 else "-inf")
        return repr(float(value)) if isinstance(value, float) else str(value)
    text = str(value).replace("\\", "\\\\").replace('"', '\\"')
    return f'"{text}"'


_MODEL_COMMENTS = {
    "latency_s": "pure delay from the setpoint to the attitude moving (s), mean of roll and pitch",
    "attitude_time_constant_s": "first-order lag of roll and pitch to their setpoints (s)",
    "thrust_latency_s": "pure delay from the thrust setpoint to the vertical speed moving (s)",
}
_MODEL_OPTIONAL = ("thrust_latency_s",)
"""Fields a vehicle file may leave out (older files, or a thrust delay that was not fitted)."""
_IDENTIFIED_COMMENTS = {
    "hover_thrust_norm": "median thrust setpoint while holding altitude (0..1)",
    "hover_thrust_from_steps_norm": "thrust at zero vertical acceleration, from the thrust steps",
    "mpc_thr_hover": "the vehicle's MPC_THR_HOVER during the flight",
    "drag_per_s": "horizontal linear drag / mass (1/s): dv/dt = g tan(tilt) - drag_per_s * v",
}


def vehicle_toml(model: VehicleModel, header: Sequence[str] = ()) -> str:
    """The vehicle file's text (loadable by `load_vehicle_model`)."""
    lines = [f"# {h}" for h in header]
    lines += ["# Apply it with `companion fly --vehicle FILE`: [model] is set over the tuning;",
              "# [identified] is for information only.", "", "[model]"]
    for key in _MODEL_COMMENTS:
        value = getattr(model, key)
        if value is None:
            lines.append(f"# {key}: not identified")
            continue
        lines.append(f"{key} = {_toml_value(value)}  # {_MODEL_COMMENTS[key]}")
    lines += ["", "[identified]"]
    for key, value in model.identified.items():
        if isinstance(value, float) and not math.isfinite(value):
            lines.append(f"# {key}: not identified")
            continue
        comment = _IDENTIFIED_COMMENTS.get(key)
        lines.append(f"{key} = {_toml_value(value)}" + (f"  # {comment}" if comment else ""))
    return "\n".join(lines) + "\n"


def vehicle_model_from_dict(doc: dict[str, Any], source: str = "vehicle file") -> VehicleModel:
    """Validate a parsed vehicle file; IdentificationError ``"<source>: model.<key>: ..."``."""
    def fail(where: str, message: str) -> IdentificationError:
        return IdentificationError(f"{source}: {where}: {message}")

    unknown = set(doc) - {"model", "identified"}
    if unknown:
        raise fail("tables", f"unknown table(s) {sorted(unknown)} (expected [model] and "
                   "optionally [identified])")
    model = doc.get("model")
    if not isinstance(model, dict):
        raise fail("model", "missing [model] table (latency_s, attitude_time_constant_s)")
    extra = set(model) - set(_MODEL_COMMENTS)
    if extra:
        raise fail("model", f"unknown field(s) {sorted(extra)} (allowed: "
                   f"{', '.join(_MODEL_COMMENTS)})")
    values = {}
    for key in _MODEL_COMMENTS:
        if key not in model and key in _MODEL_OPTIONAL:
            continue
        if key not in model:
            raise fail(f"model.{key}", "missing")
        value = model[key]
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise fail(f"model.{key}", f"expected a number, got {value!r}")
        if not math.isfinite(value):
            raise fail(f"model.{key}", f"must be finite, got {value!r}")
        if value < 0.0:
            raise fail(f"model.{key}", f"must be >= 0, got {value!r}")
        values[key] = float(value)
    identified = doc.get("identified", {})
    if not isinstance(identified, dict):
        raise fail("identified", "must be a table")
    return VehicleModel(values["latency_s"], values["attitude_time_constant_s"],
                        dict(identified), source, values.get("thrust_latency_s"))


def load_vehicle_model(path: str | Path) -> VehicleModel:
    """Read and validate a vehicle file; IdentificationError naming the file and the field."""
    p = Path(path)
    if not p.is_file():
        raise IdentificationError(f"vehicle file {path}: no such file")
    try:
        doc = parse_toml(read_text(p))
    except InputFileError as e:
        raise IdentificationError(f"vehicle file {p.name}: {e}") from None
    return vehicle_model_from_dict(doc, f"vehicle file {p.name}")


def apply_vehicle_model(tuning: Tuning, model: VehicleModel) -> Tuning:
    """``tuning`` with the vehicle's latencies and attitude time constant."""
    fields = {key: getattr(model, key) for key in _MODEL_COMMENTS
              if getattr(model, key) is not None}
    try:
        return tuning_from_dict({"model": fields}, tuning)
    except TuningError as e:
        raise IdentificationError(f"{model.source}: {e}") from None


def with_vehicle(tuning: Tuning, path: str | Path | None) -> Tuning:
    """``tuning`` with the vehicle file at ``path`` applied (None: unchanged)."""
    return tuning if path is None else apply_vehicle_model(tuning, load_vehicle_model(path))

