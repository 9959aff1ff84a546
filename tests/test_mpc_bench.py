"""The solve-time benchmark's plant: the linear model with the input delay the MPC compensates for."""

import numpy as np

from companion.bench import DelayedPlant
from companion.model import linear_model, step


def test_without_delay_the_plant_is_the_zoh_model():
    plant, model = DelayedPlant(1.0, 0.0), linear_model(1.0, 0.05, "zoh")
    rng = np.random.default_rng(1)
    x = y = np.zeros(6)
    for k in range(10):
        u, d = rng.normal(0, 0.1, 3), rng.normal(0, 0.1, 3)
        x = plant.advance(x, k * 0.05, 0.05, u, d)
        y = step(model, y, u, d)
    np.testing.assert_allclose(x, y, atol=1e-12)


def test_an_input_takes_effect_after_the_delay():
    """0.06 s delay at 0.05 s steps: over [t_k, t_k + 0.01) u_{k-2} acts, then u_{k-1}."""
    plant = DelayedPlant(1.0, 0.06)
    first, rest = linear_model(1.0, 0.01, "zoh"), linear_model(1.0, 0.04, "zoh")
    inputs = [np.array([0.1, -0.2, 0.5]) * (k + 1) for k in range(6)]
    x = y = np.zeros(6)
    zero = np.zeros(3)
    for k, u in enumerate(inputs):
        x = plant.advance(x, k * 0.05, 0.05, u, zero)
        y = step(first, y, inputs[k - 2] if k >= 2 else zero, zero)
        y = step(rest, y, inputs[k - 1] if k >= 1 else zero, zero)
        if k == 0:
            np.testing.assert_allclose(x, 0.0)  # nothing sent has arrived yet
    np.testing.assert_allclose(x, y, atol=1e-12)
