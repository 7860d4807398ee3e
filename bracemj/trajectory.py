"""The hand's target circle, Eqs. 26-27."""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from bracemj.scenario import Scenario


@dataclasses.dataclass(frozen=True)
class Circle:
    """Target circle of the hand.

    .. math::
        y_d = \\rho \\cos\\omega t + y_c,\\quad z_d = \\rho \\sin\\omega t + z_c,\\quad
        \\omega = 2\\pi / T_c

    Attributes:
        center_m: (y_c, z_c) [m].
        radius_m: rho [m].
        period_s: T_c [s].
    """

    center_m: tuple[float, float]
    radius_m: float
    period_s: float

    @classmethod
    def from_scenario(cls, scenario: Scenario) -> Circle:
        """The scenario's circle."""
        return cls(scenario.center_m, scenario.radius_m, scenario.period_s)

    def at(self, t_s):
        """Target (y_d, z_d, ydot_d, zdot_d) [m, m, m/s, m/s] at time t [s].

        A float ``t_s`` gives a tuple of floats (cheap, for the per-step loop); an array gives
        a tuple of arrays of the same shape.
        """
        w = 2.0 * math.pi / self.period_s
        if isinstance(t_s, float):
            c, s = math.cos(w * t_s), math.sin(w * t_s)
        else:
            c, s = np.cos(w * np.asarray(t_s)), np.sin(w * np.asarray(t_s))
        rho = self.radius_m
        return (rho * c + self.center_m[0], rho * s + self.center_m[1], -rho * w * s, rho * w * c)
