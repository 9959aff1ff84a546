"""Controllers by name: the one place that knows every controller class."""

from __future__ import annotations

import math

from companion.control.baselines import LqrController, PidController
from companion.control.interface import Controller
from companion.control.mpc import MpcController
from companion.control.supervisor import LimitCycleDetector, LimitCycleParams, SupervisedController
from companion.control.tuning import Tuning

CONTROLLER_NAMES = ("mpc", "mpc-offset-free", "lqr", "pid", "lqr-preview", "pid-preview")


def make_controller(name: str, tuning: Tuning) -> Controller:
    """``"mpc"`` | ``"mpc-offset-free"`` | ``"lqr"`` | ``"pid"`` | ``"lqr-preview"`` |
    ``"pid-preview"`` (the baselines with the MPC's reference preview) built from ``tuning``.

    Raises ValueError for an unknown name and TuningError for a tuning the controller cannot use
    (e.g. a terminal set that cannot be reached within the horizon).
    """
    if name == "mpc":
        return MpcController(tuning, offset_free=False)
    if name == "mpc-offset-free":
        return MpcController(tuning, offset_free=True)
    if name in ("lqr", "lqr-preview"):
        return LqrController(tuning, preview=name.endswith("-preview"))
    if name in ("pid", "pid-preview"):
        return PidController(tuning, preview=name.endswith("-preview"))
    raise ValueError(f"unknown controller {name!r} (expected one of {', '.join(CONTROLLER_NAMES)})")


def supervised(controller: Controller, name: str, tuning: Tuning, window_s: float) -> Controller:
    """An MPC (``"mpc"``, ``"mpc-offset-free"``) that hands over to the PID baseline once its
    roll, pitch or thrust limit-cycles over ``window_s`` (companion.control.supervisor); any
    other controller, or ``window_s`` = 0, as it is."""
    if not name.startswith("mpc") or window_s == 0.0:
        return controller
    tilt = math.radians(tuning.tilt_abs_max_deg)
    dc = min(-float(tuning.u_min[2]), float(tuning.u_max[2]))
    detector = LimitCycleDetector(LimitCycleParams(window_s=window_s), (tilt, tilt, dc),
                                  tuning.control_dt_s)
    return SupervisedController(controller, PidController(tuning), detector, "pid")
