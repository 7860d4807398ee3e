"""The hand's target circle, Eqs. 26-27."""

from __future__ import annotations

import numpy as np

from bracemj.scenario import Scenario


def hand_target(scenario: Scenario, t_s: np.ndarray) -> np.ndarray:
    """Target position and velocity of the hand at times t.

    .. math::
        y_d = \\rho \\cos\\omega t + y_c,\\quad z_d = \\rho \\sin\\omega t + z_c,\\quad
        \\omega = 2\\pi / T_c

    Args:
        scenario: Gives the centre (y_c, z_c), radius rho [m] and period T_c [s].
        t_s: Times [s], any shape.

    Returns:
        Array of shape t.shape + (4,): (y_d, z_d, ydot_d, zdot_d) [m, m, m/s, m/s].
    """
    t = np.asarray(t_s, dtype=float)
    w = 2.0 * np.pi / scenario.period_s
    rho = scenario.radius_m
    yc, zc = scenario.center_m
    c, s = np.cos(w * t), np.sin(w * t)
    return np.stack([rho * c + yc, rho * s + zc, -rho * w * s, rho * w * c], axis=-1)
