"""Dryden turbulence after MIL-F-8785C, low-altitude form (10 ft < h < 1000 ft).

From the wind speed at 20 ft, W20, and the height h (ft):

* scale lengths  L_w = h,  L_u = L_v = h / (0.177 + 0.000823 h)^1.2
* intensities    σ_w = 0.1 W20,  σ_u = σ_v = σ_w / (0.177 + 0.000823 h)^0.4
* mean wind      W(h) = W20 · ln(h / 0.15 ft) / ln(20 ft / 0.15 ft)  (logarithmic profile)

Forming filters in time, with V the airspeed (here the mean wind speed at h: a hovering vehicle
flies at the mean-wind airspeed), driven by unit white noise:

* H_u(s) = σ_u √(2 L_u/(π V)) / (1 + (L_u/V) s)                          (first order)
* H_v(s) = σ_v √(L_v/(π V)) (1 + √3 (L_v/V) s) / (1 + (L_v/V) s)²       (second order, same for w)

with autocorrelations R_u(τ) = σ_u² e^{−τ/T_u} and R_v(τ) = σ_v² (1 − τ/(2 T_v)) e^{−τ/T_v},
T = L/V. The filters are discretised exactly for the physics step: the state-space form
ẋ = A x + B n is advanced with x ← e^{A dt} x + w, w ~ N(0, Q_d), Q_d = P − e^{A dt} P e^{Aᵀ dt}
where P is the stationary covariance, so the sampled process has exactly the model's statistics at
any step. u is along the mean wind (the direction the air moves), v to its right (horizontal),
w down. Heights outside 10–1000 ft are clamped to that range.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from sitl_plant.config import ConfigError, check_finite, check_non_negative, check_positive

Vec3 = tuple[float, float, float]

FT_M = 0.3048
Z0_FT = 0.15  # MIL-F-8785C surface roughness for the mean wind profile
H_MIN_FT, H_MAX_FT = 10.0, 1000.0


@dataclass(frozen=True)
class DrydenIntensity:
    """Scale lengths (m), intensities (m/s) and mean wind speed (m/s) at one height."""

    length_u_m: float
    length_v_m: float
    length_w_m: float
    sigma_u_mps: float
    sigma_v_mps: float
    sigma_w_mps: float
    mean_speed_mps: float


def mil_f_8785c_low_altitude(height_m: float, wind_speed_20ft_mps: float,
                             sigma_horizontal_mps: float | None = None) -> DrydenIntensity:
    """MIL-F-8785C low-altitude scale lengths and intensities at ``height_m`` (clamped 10–1000 ft).

    ``sigma_horizontal_mps`` overrides σ_u = σ_v (σ_w then follows the MIL ratio).
    """
    h_ft = min(max(height_m / FT_M, H_MIN_FT), H_MAX_FT)
    denominator = 0.177 + 0.000823 * h_ft
    length_uv_m = h_ft / denominator ** 1.2 * FT_M
    ratio_uv_over_w = 1.0 / denominator ** 0.4
    if sigma_horizontal_mps is None:
        sigma_w = 0.1 * wind_speed_20ft_mps
        sigma_uv = sigma_w * ratio_uv_over_w
    else:
        sigma_uv = sigma_horizontal_mps
        sigma_w = sigma_uv / ratio_uv_over_w
    mean = mean_wind_speed_mps(height_m, wind_speed_20ft_mps)
    return DrydenIntensity(length_uv_m, length_uv_m, h_ft * FT_M, sigma_uv, sigma_uv, sigma_w, mean)


def mean_wind_speed_mps(height_m: float, wind_speed_20ft_mps: float) -> float:
    """MIL-F-8785C mean wind at ``height_m`` (log profile, height clamped to 10–1000 ft)."""
    h_ft = min(max(height_m / FT_M, H_MIN_FT), H_MAX_FT)
    return wind_speed_20ft_mps * math.log(h_ft / Z0_FT) / _LOG_20FT


_LOG_20FT = math.log(20.0 / Z0_FT)


@dataclass(frozen=True)
class DrydenTurbulence:
    """Dryden turbulence (plus, optionally, the mean wind of the log profile), an air velocity.

    ``wind_speed_20ft_mps`` is W20 (m/s); ``direction_from_deg`` the direction the wind comes
    FROM (degrees clockwise from north). ``airspeed_min_mps`` floors V in the forming filters
    (a calm mean wind would make the filters infinitely slow). ``height_step_m`` is how far the
    height may move before the filters are re-derived.
    """

    wind_speed_20ft_mps: float
    direction_from_deg: float = 0.0
    include_mean_wind: bool = True
    sigma_horizontal_mps: float | None = None
    airspeed_min_mps: float = 1.0
    height_step_m: float = 0.5

    def __post_init__(self) -> None:
        check_non_negative("wind_speed_20ft_mps", self.wind_speed_20ft_mps)
        check_finite("direction_from_deg", self.direction_from_deg)
        if not isinstance(self.include_mean_wind, bool):
            raise ConfigError(f"include_mean_wind: must be true or false, got "
                              f"{self.include_mean_wind!r}")
        if self.sigma_horizontal_mps is not None:
            check_non_negative("sigma_horizontal_mps", self.sigma_horizontal_mps)
        check_positive("airspeed_min_mps", self.airspeed_min_mps)
        check_positive("height_step_m", self.height_step_m)

    def intensity(self, height_m: float) -> DrydenIntensity:
        return mil_f_8785c_low_altitude(height_m, self.wind_speed_20ft_mps,
                                        self.sigma_horizontal_mps)

    def start(self, rng: np.random.Generator, dt_s: float) -> "DrydenProcess":
        return DrydenProcess(self, rng, dt_s)


@dataclass(frozen=True)
class _Discrete:
    """Exact discretisation of the three forming filters at one height and step."""

    phi_u: float
    gain_u: float
    a_v: tuple[float, float, float, float]  # e^{A dt} row-major
    chol_v: tuple[float, float, float]      # lower Cholesky factor of Q_d (l11, l21, l22)
    c_v: tuple[float, float]
    a_w: tuple[float, float, float, float]
    chol_w: tuple[float, float, float]
    c_w: tuple[float, float]
    stationary_v: tuple[float, float]       # std of the two states (uncorrelated when stationary)
    stationary_w: tuple[float, float]


_GL_NODES, _GL_WEIGHTS = np.polynomial.legendre.leggauss(24)


def _second_order(time_constant_s: float, sigma: float, dt_s: float):
    """e^{A dt}, chol(Q_d), output row C and stationary state std for (1+√3Ts)/(1+Ts)²."""
    a = 1.0 / time_constant_s
    e = math.exp(-a * dt_s)
    ad = (e * (1 + a * dt_s), e * dt_s, -e * a * a * dt_s, e * (1 - a * dt_s))
    p11, p22 = 1.0 / (4 * a ** 3), 1.0 / (4 * a)  # stationary covariance for unit white noise
    # Q_d = ∫0^dt e^{Aτ} B Bᵀ e^{Aᵀτ} dτ with e^{Aτ} B = e^{−aτ} (τ, 1 − aτ): Gauss–Legendre is
    # exact enough and, unlike P − Ad P Adᵀ, free of cancellation when a·dt is tiny.
    tau = 0.5 * dt_s * (_GL_NODES + 1.0)
    weight = 0.5 * dt_s * _GL_WEIGHTS * np.exp(-2.0 * a * tau)
    g1, g2 = tau, 1.0 - a * tau
    q11 = float(np.sum(weight * g1 * g1))
    q12 = float(np.sum(weight * g1 * g2))
    q22 = float(np.sum(weight * g2 * g2))
    l11 = math.sqrt(max(q11, 0.0))
    l21 = q12 / l11 if l11 > 0 else 0.0
    l22 = math.sqrt(max(q22 - l21 * l21, 0.0))
    # Output y = k (x1 + √3 T x2) has variance k² T³ when stationary: scale it to σ².
    t = time_constant_s
    k = sigma / t ** 1.5
    return ad, (l11, l21, l22), (k, k * math.sqrt(3.0) * t), (math.sqrt(p11), math.sqrt(p22))


def discretise(intensity: DrydenIntensity, airspeed_mps: float, dt_s: float) -> _Discrete:
    tu = intensity.length_u_m / airspeed_mps
    phi_u = math.exp(-dt_s / tu)
    gain_u = intensity.sigma_u_mps * math.sqrt(-math.expm1(-2.0 * dt_s / tu))
    av, lv, cv, sv = _second_order(intensity.length_v_m / airspeed_mps, intensity.sigma_v_mps, dt_s)
    aw, lw, cw, sw = _second_order(intensity.length_w_m / airspeed_mps, intensity.sigma_w_mps, dt_s)
    return _Discrete(phi_u, gain_u, av, lv, cv, aw, lw, cw, sv, sw)


class DrydenProcess:
    """Stateful Dryden turbulence; starts in its stationary distribution."""

    def __init__(self, model: DrydenTurbulence, rng: np.random.Generator, dt_s: float) -> None:
        check_positive("dt_s", dt_s)
        self.model = model
        self._dt_s = dt_s
        self._rng = rng
        self._rows: list[list[float]] = []
        self._i = 0
        chi = math.radians(model.direction_from_deg + 180.0)  # direction the air moves
        self._along = (math.cos(chi), math.sin(chi))
        self._height_bin: int | None = None
        self._d: _Discrete | None = None
        self._started = False
        self._u = 0.0
        self._v = [0.0, 0.0]
        self._w = [0.0, 0.0]

    def _normals(self) -> list[float]:
        if self._i >= len(self._rows):
            self._rows = self._rng.standard_normal((2048, 5)).tolist()
            self._i = 0
        row = self._rows[self._i]
        self._i += 1
        return row

    def _filters_for(self, height_m: float) -> _Discrete:
        bin_ = round(height_m / self.model.height_step_m)
        if bin_ != self._height_bin or self._d is None:
            self._height_bin = bin_
            intensity = self.model.intensity(bin_ * self.model.height_step_m)
            airspeed = max(intensity.mean_speed_mps, self.model.airspeed_min_mps)
            self._d = discretise(intensity, airspeed, self._dt_s)
        return self._d

    def turbulence(self, height_m: float) -> tuple[float, float, float]:
        """Advance one step; turbulence (u along the wind, v to its right, w down), m/s."""
        d = self._filters_for(height_m)
        n = self._normals()
        v, w = self._v, self._w
        if not self._started:
            self._started = True
            i = self.model.intensity(self._height_bin * self.model.height_step_m)
            self._u = i.sigma_u_mps * n[0]
            v[0], v[1] = d.stationary_v[0] * n[1], d.stationary_v[1] * n[2]
            w[0], w[1] = d.stationary_w[0] * n[3], d.stationary_w[1] * n[4]
        else:
            self._u = d.phi_u * self._u + d.gain_u * n[0]
            a, l = d.a_v, d.chol_v
            v[0], v[1] = (a[0] * v[0] + a[1] * v[1] + l[0] * n[1],
                          a[2] * v[0] + a[3] * v[1] + l[1] * n[1] + l[2] * n[2])
            a, l = d.a_w, d.chol_w
            w[0], w[1] = (a[0] * w[0] + a[1] * w[1] + l[0] * n[3],
                          a[2] * w[0] + a[3] * w[1] + l[1] * n[3] + l[2] * n[4])
        return (self._u,
                d.c_v[0] * v[0] + d.c_v[1] * v[1],
                d.c_w[0] * w[0] + d.c_w[1] * w[1])

    def sample(self, t_s: float, pos_ned_m: Vec3, height_m: float) -> Vec3:
        u, v, w = self.turbulence(height_m)
        cn, ce = self._along
        if self.model.include_mean_wind:  # the exact height, not the filters' height bin
            u += mean_wind_speed_mps(height_m, self.model.wind_speed_20ft_mps)
        # v is to the right of the direction the air moves: (−sin χ, cos χ) in NED.
        return (u * cn - v * ce, u * ce + v * cn, w)
