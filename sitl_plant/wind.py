"""Wind models: small frozen value objects, and the seeded processes they start.

A *model* (``ConstantWind``, ``SquareGust``, ``GaussianWind``, ``DrydenTurbulence``) is a frozen
dataclass of parameters. ``model.start(rng, dt_s)`` returns a *process* whose
``sample(t_s, pos_ned_m, height_m)`` gives the wind vector for the physics step that begins at
``t_s`` (scenario time, s). Processes are sampled once per physics step, in order; stochastic ones
draw only from the injected ``numpy.random.Generator``, so a seed reproduces them exactly.

The signal models (constant, gust, Gaussian) are unit-agnostic 3-vectors in NED: a
:class:`WindComponent` says whether the vector is a **force** on the centre of mass (N) or an **air
velocity** (m/s) that acts through the vehicle's drag. Dryden turbulence is an air velocity by
nature; used as a force it is turned into the drag force on a vehicle at rest in that air.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal, Protocol

import numpy as np

from sitl_plant.config import ConfigError, check_finite, check_non_negative, check_triple
from sitl_plant.dryden import DrydenTurbulence

Vec3 = tuple[float, float, float]
ZERO3: Vec3 = (0.0, 0.0, 0.0)
ActsAs = Literal["force", "velocity"]

__all__ = [
    "ActsAs", "ConstantWind", "DrydenTurbulence", "GaussianWind", "SquareGust", "WindComponent",
    "WindModel", "WindProcess", "wind_from_direction",
]


class WindProcess(Protocol):
    def sample(self, t_s: float, pos_ned_m: Vec3, height_m: float) -> Vec3:
        """Wind vector (NED) during the physics step that starts at ``t_s``; call once per step."""


class WindModel(Protocol):
    def start(self, rng: np.random.Generator, dt_s: float) -> WindProcess:
        """A fresh process of this model, stepped every ``dt_s`` seconds."""


# --- deterministic models ---------------------------------------------------------------------------


@dataclass(frozen=True)
class ConstantWind:
    """A steady vector (NED; N or m/s depending on the component)."""

    value_ned: Vec3

    def __post_init__(self) -> None:
        check_triple("value_ned", self.value_ned)

    def start(self, rng: np.random.Generator, dt_s: float) -> "ConstantWind":
        return self

    def sample(self, t_s: float, pos_ned_m: Vec3, height_m: float) -> Vec3:
        return self.value_ned


@dataclass(frozen=True)
class SquareGust:
    """``value_ned`` while ``start_s <= t < end_s``, zero otherwise (amplitude × direction in one)."""

    start_s: float
    end_s: float
    value_ned: Vec3

    def __post_init__(self) -> None:
        check_finite("start_s", self.start_s)
        check_finite("end_s", self.end_s)
        if not self.end_s > self.start_s:
            raise ConfigError(f"end_s: must be > start_s ({self.start_s!r}), got {self.end_s!r}")
        check_triple("value_ned", self.value_ned)

    def start(self, rng: np.random.Generator, dt_s: float) -> "SquareGust":
        return self

    def sample(self, t_s: float, pos_ned_m: Vec3, height_m: float) -> Vec3:
        # A small tolerance so a gust on a step boundary (2.5 s at 500 Hz) starts on that step.
        if self.start_s - 1e-9 <= t_s < self.end_s - 1e-9:
            return self.value_ned
        return ZERO3


# --- Gaussian ----------------------------------------------------------------------------------------


@dataclass(frozen=True)
class GaussianWind:
    """Gaussian vector per NED axis, independent axes: ``mean_ned + σ·noise``.

    ``correlation_time_s == 0``: white noise, a fresh draw every ``sample_period_s`` held in between
    (0 = every physics step). ``correlation_time_s > 0``: first-order Gauss–Markov process with
    that time constant and stationary standard deviation ``sigma_ned`` (exact discretisation).
    """

    sigma_ned: Vec3
    mean_ned: Vec3 = ZERO3
    correlation_time_s: float = 0.0
    sample_period_s: float = 0.0

    def __post_init__(self) -> None:
        check_triple("sigma_ned", self.sigma_ned, check_non_negative)
        check_triple("mean_ned", self.mean_ned)
        check_non_negative("correlation_time_s", self.correlation_time_s)
        check_non_negative("sample_period_s", self.sample_period_s)
        if self.correlation_time_s > 0 and self.sample_period_s > 0:
            raise ConfigError("sample_period_s: only for white noise (correlation_time_s = 0)")

    def start(self, rng: np.random.Generator, dt_s: float) -> WindProcess:
        if self.correlation_time_s > 0:
            return _GaussMarkovProcess(self, rng, dt_s)
        return _WhiteProcess(self, rng, dt_s)


class _NormalStream:
    """Standard normal draws from ``rng`` in blocks (one Generator call per few thousand steps)."""

    def __init__(self, rng: np.random.Generator, width: int, block: int = 2048) -> None:
        self._rng, self._width, self._block = rng, width, block
        self._rows: list[list[float]] = []
        self._i = 0

    def next(self) -> list[float]:
        if self._i >= len(self._rows):
            self._rows = self._rng.standard_normal((self._block, self._width)).tolist()
            self._i = 0
        row = self._rows[self._i]
        self._i += 1
        return row


class _WhiteProcess:
    def __init__(self, model: GaussianWind, rng: np.random.Generator, dt_s: float) -> None:
        self._m = model
        self._normal = _NormalStream(rng, 3, block=256)
        self._period_s = max(model.sample_period_s, dt_s)
        self._index = -1
        self._value = model.mean_ned

    def sample(self, t_s: float, pos_ned_m: Vec3, height_m: float) -> Vec3:
        index = math.floor(t_s / self._period_s + 1e-9)
        if index != self._index:
            self._index = index
            n = self._normal.next()
            mu, s = self._m.mean_ned, self._m.sigma_ned
            self._value = (mu[0] + s[0] * n[0], mu[1] + s[1] * n[1], mu[2] + s[2] * n[2])
        return self._value


class _GaussMarkovProcess:
    def __init__(self, model: GaussianWind, rng: np.random.Generator, dt_s: float) -> None:
        self._m = model
        self._normal = _NormalStream(rng, 3)
        self._phi = math.exp(-dt_s / model.correlation_time_s)
        self._gain = math.sqrt(-math.expm1(-2.0 * dt_s / model.correlation_time_s))
        s = model.sigma_ned
        n = self._normal.next()
        self._x = [s[0] * n[0], s[1] * n[1], s[2] * n[2]]  # start in the stationary distribution
        self._first = True

    def sample(self, t_s: float, pos_ned_m: Vec3, height_m: float) -> Vec3:
        x, s, phi, g = self._x, self._m.sigma_ned, self._phi, self._gain
        if self._first:
            self._first = False
        else:
            n = self._normal.next()
            x[0] = phi * x[0] + g * s[0] * n[0]
            x[1] = phi * x[1] + g * s[1] * n[1]
            x[2] = phi * x[2] + g * s[2] * n[2]
        mu = self._m.mean_ned
        return (mu[0] + x[0], mu[1] + x[1], mu[2] + x[2])


# --- composition -------------------------------------------------------------------------------------


@dataclass(frozen=True)
class WindComponent:
    """One wind model and how it acts: ``"force"`` (N on the CoM) or ``"velocity"`` (air, m/s)."""

    model: ConstantWind | SquareGust | GaussianWind | DrydenTurbulence
    acts_as: ActsAs

    def __post_init__(self) -> None:
        if self.acts_as not in ("force", "velocity"):
            raise ConfigError(f"acts_as: must be 'force' or 'velocity', got {self.acts_as!r}")


def wind_from_direction(speed_mps: float, direction_from_deg: float) -> Vec3:
    """Horizontal air velocity in NED (m/s) of a wind of ``speed_mps`` blowing FROM
    ``direction_from_deg`` (degrees clockwise from north, meteorological/ArduPilot convention:
    0 = from the north, so the air moves south)."""
    chi = math.radians(direction_from_deg)
    return (-speed_mps * math.cos(chi), -speed_mps * math.sin(chi), 0.0)
