"""Motor energy integration against the closed form of a locked rotor under constant voltage."""

import mujoco
import numpy as np
import pytest

from bracemj import Scenario
from bracemj.energy import locked_rotor_energy, step_energy
from bracemj.model import build_model

VOLTS = np.array([1.0, -2.0, 3.0, 0.5])  # a different constant voltage on each motor [V]
T_S = 1.0  # six electrical time constants L/R = 0.167 s


def _locked_run(timestep_s: float):
    """Constant voltage, every joint held at rest (qvel reset to 0 after each step)."""
    s = Scenario(braced=False, timestep_s=timestep_s, duration_s=T_S)
    arm = build_model(s)
    m = arm.model
    m.opt.gravity[:] = 0.0
    d = mujoco.MjData(m)
    n = s.steps
    cur = np.zeros((n + 1, m.nu))
    for k in range(n):
        d.ctrl[:] = VOLTS
        mujoco.mj_step(m, d)
        d.qpos[:] = 0.0
        d.qvel[:] = 0.0
        cur[k + 1] = d.act
    return arm, cur, n


@pytest.mark.parametrize("timestep_s", [1e-3, 1e-2])
def test_locked_rotor_current_and_energy(timestep_s):
    arm, cur, n = _locked_run(timestep_s)
    t = np.arange(n + 1) * timestep_s
    r, ind = arm.resistance_ohm, arm.inductance_H
    # MuJoCo integrates the winding current exactly over a step, so the samples lie on
    # I(t) = V/R (1 - exp(-t R/L)) to round-off, at any step size.
    expected = VOLTS / r * (1.0 - np.exp(-t[:, None] * r / ind))
    np.testing.assert_allclose(cur, expected, rtol=1e-10, atol=1e-12)
    e = step_energy(
        voltage_V=np.broadcast_to(VOLTS, (n, 4)), current_before_A=cur[:-1], current_after_A=cur[1:],
        joint_velocity_rad_per_s=np.zeros((n, 4)), resistance_ohm=r, inductance_H=ind,
        motorconst_Nm_per_A=arm.motorconst_Nm_per_A, gear=arm.gear, timestep_s=timestep_s,
    ).sum(axis=0)
    closed = [locked_rotor_energy(voltage_V=v, resistance_ohm=r[0], inductance_H=ind[0], time_s=T_S) for v in VOLTS]
    # The per-step formula integrates the same ODE exactly, so the sum is the closed form.
    np.testing.assert_allclose(e, closed, rtol=1e-9)


def test_regeneration_is_negative_energy():
    """Back-EMF larger than the applied voltage drives current backwards: energy flows out."""
    ones = np.ones((1, 1))
    e = step_energy(
        voltage_V=ones * 1.0, current_before_A=ones * -1.0, current_after_A=ones * -1.0,
        joint_velocity_rad_per_s=ones * 5.0, resistance_ohm=np.array([0.6]), inductance_H=np.array([0.1]),
        motorconst_Nm_per_A=np.array([0.2]), gear=np.array([3.0]), timestep_s=1e-3,
    )
    # v = 1 V, back-EMF 3 V: charge (1 - 3) h / R < 0
    assert e[0, 0] == pytest.approx(1.0 * (1.0 - 3.0) * 1e-3 / 0.6)
