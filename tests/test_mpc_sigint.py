"""A Ctrl-C that arrives while OSQP solves reaches the process: OSQP's own SIGINT listener
takes it during a solve (and reports 'interrupted'), so the MPC passes it on."""

import dataclasses
import os
import signal
import threading

import numpy as np

from companion.control.factory import make_controller
from companion.control.tuning import Tuning


def test_a_sigint_during_a_solve_reaches_the_process_handler_and_the_step_falls_back():
    # tolerances no solve meets, a long budget: each solve runs until something stops it
    t = dataclasses.replace(Tuning(), osqp_eps_abs=1e-15, osqp_eps_rel=1e-15,
                            osqp_max_iter=10**7, time_budget_s=8.0, terminal_set="none")
    mpc = make_controller("mpc", t)
    seen = []
    previous = signal.signal(signal.SIGINT, lambda signum, frame: seen.append(signum))
    timer = threading.Timer(0.5, os.kill, (os.getpid(), signal.SIGINT))
    try:
        timer.start()
        out = mpc.step(np.array([1.0, -1.0, -2.0, 0.0, 0.0, 0.0]), np.zeros(6), np.zeros(3))
    finally:
        timer.cancel()
        signal.signal(signal.SIGINT, previous)
    assert "interrupted" in out.status and out.fallback   # OSQP was stopped by the signal ...
    assert seen == [signal.SIGINT]                         # ... and the process still got it
