"""The evaluation's cases, flight specifications and results: what `evaluate` flies and
`report` writes up, in one module both import."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import asdict, dataclass, field

import numpy as np

from companion.control.invariant import lqr
from companion.control.model import continuous_matrices, linear_model
from companion.control.tuning import load_tuning
from companion.flight.mission import Mission, Waypoint, load_mission

CONTROLLERS = ("mpc", "mpc-offset-free", "lqr", "lqr-preview", "pid", "pid-preview")
"""Controllers compared, in report order (pid = PX4-style cascaded position controller; the
``-preview`` ones see the reference ahead as the MPC does)."""

PREVIEW = {"mpc": True, "mpc-offset-free": True, "lqr": False, "lqr-preview": True,
           "pid": False, "pid-preview": True}
"""Whether a controller sees the reference ahead (the MPC's N rows) or only the current one."""


def flies(case: "Case", controller: str) -> bool:
    """Whether an evaluation flies ``controller`` on ``case``: a preview variant only where the
    reference moves (on a hover it is the same flight as without)."""
    return not controller.endswith("-preview") or case.kind != "hover"


@dataclass(frozen=True)
class Case:
    """One evaluation case: a wind scenario, a mission and a tuning profile."""

    name: str
    scenario: str
    """Plant scenario (sitl_plant/scenarios/<name>.toml)."""
    mission: str
    """Bundled mission name (companion/missions) or "hover-20" (defined here)."""
    profile: str
    """Tuning profile (companion/profiles/<name>.toml)."""
    paper: bool
    """Compared with the paper's reported figures."""
    kind: str
    """"step" (the paper's step), "hover" (disturbance rejection) or "waypoints"."""
    description: str
    plant_params: tuple[str, ...] = ()
    """``--param NAME=VALUE`` for the plant: the vehicle the case flies."""


PAPER_VEHICLE = ("MC_ROLL_P=12", "MC_PITCH_P=12", "MC_ROLLRATE_P=0.5", "MC_PITCHRATE_P=0.5",
                 "MC_ROLLRATE_D=0.01", "MC_PITCHRATE_D=0.01")
"""The paper's model takes the attitude as set at once: its cases fly the plant with PX4's
roll and pitch gains at the top of PX4's ranges (a ±10° step: t63 112 ms, t90 142 ms, against
258 / 410 ms with PX4's defaults: the medians of PX4's recorded probe replayed through the plant,
``sitl_plant.replay.replay(reference_record(10), params=...)`` with these as ``NAME, VALUE``
pairs). On PX4's default gains the paper profile's 6-state model limit-cycles, as it does on
PX4 SITL."""

CASES: dict[str, Case] = {c.name: c for c in (
    Case("paper-constant", "paper-constant", "paper", "paper", True, "step",
         "the paper's steady wind: 0.1 N force on north, east and up", PAPER_VEHICLE),
    Case("paper-gust", "paper-gust", "paper", "paper", True, "step",
         "the paper's gust: 0.5 N square wave on north, east and up, 2.5–3.0 s", PAPER_VEHICLE),
    Case("paper-gaussian", "paper-gaussian", "paper", "paper", True, "step",
         "the paper's erratic wind: zero-mean Gaussian force, σ = 0.1 N per axis", PAPER_VEHICLE),
    Case("breeze-hover", "breeze", "hover-20", "default", False, "hover",
         "steady 3 m/s breeze through drag; 20 s hover"),
    Case("breeze-waypoints", "breeze", "square", "default", False, "waypoints",
         "steady 3 m/s breeze through drag; 4 m square at 1 m/s"),
    Case("dryden-light-hover", "dryden-light", "hover-20", "default", False, "hover",
         "Dryden light turbulence with mean wind; 20 s hover"),
    Case("dryden-light-waypoints", "dryden-light", "square", "default", False, "waypoints",
         "Dryden light turbulence with mean wind; 4 m square at 1 m/s"),
    Case("dryden-moderate-hover", "dryden-moderate", "hover-20", "default", False, "hover",
         "Dryden moderate turbulence with mean wind; 20 s hover"),
    Case("dryden-moderate-waypoints", "dryden-moderate", "square", "default", False,
         "waypoints", "Dryden moderate turbulence with mean wind; 4 m square at 1 m/s"),
)}
"""The default set, in report order."""

HOVER_S = 20.0
"""Hold of the evaluation's hover: four times the paper's 5 s, a third of the bundled 60 s
hover (which would not fit the 10-minute budget of the default set)."""


def case_mission(name: str) -> Mission:
    """The mission a case names: a bundled one or "hover-20"."""
    if name == "hover-20":
        return Mission(name="hover-20", source="companion.evaluation.cases:hover-20", waypoints=(
            Waypoint(pos_ned_m=(0.0, 0.0, -2.0), yaw_deg=0.0, hold_s=HOVER_S, speed_mps=0.0),))
    return load_mission(name)


@dataclass(frozen=True)
class FlightSpec:
    """One flight to fly: everything that decides its outcome."""

    case: str
    controller: str
    seed: int
    speed_factor: float
    purpose: str = "main"
    """"main", "repeat" (same flight again: reproducibility) or "speed-1" (faithfulness)."""
    wind_level: float = 1.0
    """Scale on the scenario's wind (forces, air velocities, turbulence intensities; 1 = as the
    scenario has it): the plant's ``--wind-scale`` (docs/plant-server.md)."""
    airframe: str = ""
    """Name of the airframe flown ("" = the case's own vehicle)."""
    plant_args: tuple[str, ...] = ()
    """The airframe's plant arguments (``--param NAME=VALUE``, ``--vehicle FILE``), after the
    case's own ``plant_params`` (so they override them)."""
    lockstep: bool = False
    """Run the plant in lockstep with the companion (simulated time waits for its steps)."""
    case_def: Case | None = None
    """A case that is not one of CASES (a campaign's own); None = ``CASES[case]``."""

    @property
    def definition(self) -> Case:
        """The case flown: ``case_def`` or ``CASES[case]``."""
        return self.case_def if self.case_def is not None else CASES[self.case]

    @property
    def run_id(self) -> str:
        suffix = "" if self.purpose == "main" else f"--{self.purpose}"
        level = "" if self.wind_level == 1.0 else f"--wind{self.wind_level:g}"
        airframe = f"--{self.airframe}" if self.airframe else ""
        return f"{self.case}{level}{airframe}--{self.controller}--seed{self.seed}{suffix}"

    def command(self) -> str:
        """The command that flies (and reports) this flight alone."""
        return (f"companion evaluate --case {self.case} --controller {self.controller} "
                f"--seed {self.seed} --speed-factor {self.speed_factor:g}")


@dataclass
class FlightResult:
    """What one flight gave: its outcome, the figures measured, where its logs are."""

    spec: FlightSpec
    outcome: str
    """FlightSummary.outcome ("landed", "aborted: ...") or "error: ..." if it never flew."""
    wall_s: float
    metrics: dict[str, float] = field(default_factory=dict)
    """Flat figures (see :func:`measure`); empty if the flight did not produce logs."""
    flight_log: str = ""
    truth_log: str = ""
    summary: dict = field(default_factory=dict)
    """The companion's own FlightSummary, as a dict (loop statistics, events)."""

    @property
    def ok(self) -> bool:
        return bool(self.metrics) and not self.outcome.startswith("error")

    def to_json(self) -> dict:
        d = asdict(self)
        d["spec"] = asdict(self.spec)
        d["run_id"] = self.spec.run_id
        return d


def expected_plain_offset_m(profile: str, force_ned_n: Sequence[float]) -> float:
    """3-D steady offset of a controller without integral action (the MPC near its goal is the
    LQR u = −K (x − r)) under a constant force: at equilibrium B_c u = −F/m and the position
    error is −K_pos⁻¹ u (as tests/test_closed_loop.py derives). NaN if it cannot be computed."""
    try:
        t = load_tuning(profile)
        model = linear_model(t.mass_kg, t.ts_s, t.discretisation)  # type: ignore[arg-type]
        k = lqr(model.a, model.b, t.q, t.r).k
        bc = continuous_matrices(t.mass_kg)[1][3:]
        u_eq = np.linalg.solve(bc, -np.asarray(force_ned_n, float) / t.mass_kg)
        return float(np.linalg.norm(np.linalg.solve(k[:, :3], u_eq)))
    except Exception:  # a control-core API change must not stop a report
        return float("nan")
