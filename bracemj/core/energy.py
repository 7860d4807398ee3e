"""Motor energy of Eqs. 28-29 and 32-33, integrated exactly as MuJoCo steps the motor.

Over one step of length h MuJoCo holds the voltage v and the back-EMF K k qdot of the step's
start, and integrates the winding current exactly (``<dcmotor>`` with inductance):

.. math::
    L \\frac{dI}{dt} = v - R I - K k \\dot q .

Integrating that equation over the step gives the charge that flowed, so the input energy of
the step is exact for the simulated motor, with no quadrature error:

.. math::
    \\int_{t_k}^{t_k+h} v I\\,dt = \\frac{v}{R}\\Big[(v - K k \\dot q_k)\\,h - L\\,(I_{k+1} - I_k)\\Big].
"""

from __future__ import annotations

import numpy as np


def step_energy(
    *,
    voltage_V: np.ndarray,
    current_before_A: np.ndarray,
    current_after_A: np.ndarray,
    joint_velocity_rad_per_s: np.ndarray,
    resistance_ohm: np.ndarray,
    inductance_H: np.ndarray,
    motorconst_Nm_per_A: np.ndarray,
    gear: np.ndarray,
    timestep_s: float,
) -> np.ndarray:
    """Electrical input energy of each motor in each step [J] (negative while regenerating).

    Args:
        voltage_V: Terminal voltage held over each step, (steps, nu) [V].
        current_before_A: Winding current at each step's start, (steps, nu) [A].
        current_after_A: Winding current at each step's end, (steps, nu) [A].
        joint_velocity_rad_per_s: Joint velocity at each step's start, (steps, nu) [rad/s].
        resistance_ohm: R per motor, (nu,) [Ohm].
        inductance_H: L per motor, (nu,) [H].
        motorconst_Nm_per_A: K per motor, (nu,) [N m/A = V s/rad].
        gear: Reduction ratio k per motor, (nu,) [-].
        timestep_s: Step length h [s].

    Returns:
        (steps, nu) energies [J].
    """
    return winding_energy(voltage_V, current_before_A, current_after_A, joint_velocity_rad_per_s, resistance_ohm,
                          inductance_H, motorconst_Nm_per_A, gear, timestep_s)


Value = float | np.ndarray


def winding_energy(v_V: Value, i0_A: Value, i1_A: Value, w_rad_per_s: Value, r_ohm: Value, l_H: Value,
                   k_Nm_per_A: Value, gear: Value, h_s: float) -> Value:
    """The formula of :func:`step_energy`, positional, on arrays or on numbers: the input energy [J]
    of a step of h [s] at voltage v [V], current i0 -> i1 [A], joint velocity w [rad/s], winding
    R [Ohm], L [H], motor constant K [N m/A] and gear ratio [-]. :mod:`bracemj.engine.fold` compiles
    this same function with numba, per motor and step, so both evaluate it in one order of operations.
    """
    back_emf_V = k_Nm_per_A * gear * w_rad_per_s
    flux_change = l_H * (i1_A - i0_A)
    charge_C = ((v_V - back_emf_V) * h_s - flux_change) / r_ohm
    return v_V * charge_C


def locked_rotor_energy(*, voltage_V: float, resistance_ohm: float, inductance_H: float, time_s: float) -> float:
    """Closed form of E(T) = int_0^T v I dt for a locked rotor under constant voltage [J].

    .. math::
        I(t) = \\frac{V}{R}\\left(1 - e^{-tR/L}\\right),\\qquad
        E(T) = \\frac{V^2}{R}\\left[T - \\frac{L}{R}\\left(1 - e^{-TR/L}\\right)\\right].
    """
    tau = inductance_H / resistance_ohm
    return voltage_V**2 / resistance_ohm * (time_s - tau * (1.0 - np.exp(-time_s / tau)))
