"""The version-sensitive MuJoCo calls of :mod:`bracemj.core.compat` against a direct computation."""

from __future__ import annotations

import mujoco
import numba
import numpy as np

from bracemj.core import compat, compat_compiled

#: A chain with every kind of constraint row: an equality (joint coupling), dry friction, a
#: limit it runs into, and a contact of its tip with the floor.
CHAIN = """
<mujoco>
  <option timestep="0.002"/>
  <worldbody>
    <geom name="floor" type="plane" size="2 2 0.1"/>
    <body pos="0 0 0.5">
      <joint name="a" type="hinge" axis="0 1 0" frictionloss="0.7" range="-0.3 0.3" limited="true"/>
      <geom type="capsule" fromto="0 0 0 0.4 0 0" size="0.03"/>
      <body pos="0.4 0 0">
        <joint name="b" type="hinge" axis="0 1 0" frictionloss="0.4"/>
        <geom type="capsule" fromto="0 0 0 0.4 0 0" size="0.03"/>
        <body pos="0.4 0 0">
          <joint name="c" type="hinge" axis="0 1 0"/>
          <geom type="sphere" pos="0.3 0 0" size="0.05"/>
        </body>
      </body>
    </body>
  </worldbody>
  <equality><joint joint1="c" joint2="b" polycoef="0 0.5 0 0 0"/></equality>
</mujoco>
"""


def test_joint_side_force_is_the_sum_over_the_non_contact_rows():
    """Along a falling run that hits its limit and the floor: every row of the first ne + nf + nl is
    an equality, friction or limit row and every later one a contact row, and the force equals
    J^T f summed over the rows of those types from the dense Jacobian (mj_mulJacTVec not used)."""
    m = mujoco.MjModel.from_xml_string(CHAIN)
    d = mujoco.MjData(m)
    seen = set()
    contact_types = {int(mujoco.mjtConstraint.mjCNSTR_CONTACT_FRICTIONLESS),
                     int(mujoco.mjtConstraint.mjCNSTR_CONTACT_PYRAMIDAL),
                     int(mujoco.mjtConstraint.mjCNSTR_CONTACT_ELLIPTIC)}
    for _ in range(600):
        mujoco.mj_step(m, d)
        n, k = int(d.nefc), int(d.ne + d.nf + d.nl)
        types = d.efc_type[:n]
        assert all(int(t) in {int(x) for x in compat.JOINT_SIDE_ROWS} for t in types[:k])
        assert all(int(t) in contact_types for t in types[k:])
        seen |= {int(t) for t in types}
        dense = compat.constraint_jacobian(m, d)
        side = np.isin(types, compat.JOINT_SIDE_ROWS)
        expected = dense[side].T @ d.efc_force[:n][side]
        np.testing.assert_allclose(compat.joint_side_force(m, d), expected, rtol=1e-12, atol=1e-12)
    # The run met every kind of row (so the order was checked, not assumed).
    assert {int(mujoco.mjtConstraint.mjCNSTR_EQUALITY), int(mujoco.mjtConstraint.mjCNSTR_FRICTION_DOF),
            int(mujoco.mjtConstraint.mjCNSTR_LIMIT_JOINT)} <= seen
    assert seen & contact_types


@numba.njit
def _c_steps(model, data, count, clock):
    """``count`` steps by C calls (bracemj.core.compat_compiled), the time read by mj_getState after each."""
    m, d = compat_compiled.pointer(model), compat_compiled.pointer(data)
    for i in range(count):
        compat_compiled.mj_step1(m, d)
        compat_compiled.mj_step2(m, d)
        compat_compiled.mj_get_state(m, d, compat_compiled.pointer(clock[i:].ctypes.data), compat_compiled.STATE_TIME)


def test_compiled_mj_step_is_the_bindings_step_bit_for_bit():
    """mj_step1 + mj_step2 called from compiled code and through the Python bindings, from one state
    over a run that meets every kind of constraint row: the full physics state, the accelerations and
    the constraint forces equal bit for bit after every step, and mj_getState's time is data.time."""
    m = mujoco.MjModel.from_xml_string(CHAIN)
    a, b = mujoco.MjData(m), mujoco.MjData(m)
    spec = int(mujoco.mjtState.mjSTATE_FULLPHYSICS)
    state_a, state_b = np.empty(mujoco.mj_stateSize(m, spec)), np.empty(mujoco.mj_stateSize(m, spec))
    clock = np.full(1, np.nan)
    nefc = set()
    for _ in range(600):
        _c_steps(compat_compiled.address(m), compat_compiled.address(a), 1, clock)
        mujoco.mj_step1(m, b)
        mujoco.mj_step2(m, b)
        mujoco.mj_getState(m, a, state_a, spec)
        mujoco.mj_getState(m, b, state_b, spec)
        np.testing.assert_array_equal(state_a, state_b, strict=True)
        np.testing.assert_array_equal(a.qacc, b.qacc, strict=True)
        np.testing.assert_array_equal(a.efc_force, b.efc_force, strict=True)
        assert clock[0] == a.time == b.time
        nefc.add(int(a.nefc))
    assert max(nefc) > 0   # (constraint rows were met)


def test_constraint_fields_are_the_bindings_counts_and_forces():
    """Along the chain's run (equality, friction, limit and contact rows come and go): the counts and
    the efc_force rows read at constraint_fields' offsets equal the bindings' ne, nf, nl, nefc and
    efc_force after every step (read with ctypes, independently of the compiled loads)."""
    import ctypes

    m = mujoco.MjModel.from_xml_string(CHAIN)
    d = mujoco.MjData(m)
    seen = set()
    for _ in range(600):
        mujoco.mj_step(m, d)
        fields = compat_compiled.constraint_fields(d)
        assert fields is not None
        base = compat_compiled.address(d)
        counts = [ctypes.c_int.from_address(base + fields.counts + ctypes.sizeof(ctypes.c_int) * i).value
                  for i in range(4)]
        assert counts == [d.ne, d.nf, d.nl, d.nefc]
        rows = ctypes.c_void_p.from_address(base + fields.efc_force).value
        if d.nefc:
            forces = np.ctypeslib.as_array((ctypes.c_double * d.nefc).from_address(rows))
            np.testing.assert_array_equal(forces, d.efc_force, strict=True)
        seen.add((d.ne > 0, d.nf > 0, d.nl > 0, d.nefc > d.ne + d.nf + d.nl))
    assert (True, True, True, True) in seen   # every kind of row at once
