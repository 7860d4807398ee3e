r"""Independent dynamics: MuJoCo's M (with reflected rotor inertia), bias forces, elbow and hand
Jacobians and :math:`\dot J\dot q` against (a) finite differences of MuJoCo's own kinematics and
(b) Pinocchio; and Pinocchio's rigid constrained dynamics against Eq. 1.

(a) From positions only: Jacobians by central differences of the site positions; M from the
bodies' centre-of-mass and rotation Jacobians (differenced) plus the motors' k^2 I_m,

.. math::
    M = \sum_b m_b J_{c,b}^T J_{c,b} + J_{\omega,b}^T I_b J_{\omega,b} + \mathrm{diag}(k^2 I_m);

gravity as the gradient of the potential energy and Coriolis/centrifugal forces from
Lagrange's equations, :math:`c = \dot M \dot q - \tfrac12 \partial_q(\dot q^T M \dot q)`, with M
differenced along the velocity; :math:`\dot J\dot q` by differencing J along the velocity.

(b) Pinocchio parses ``mjcf/arm.xml`` itself (not ``MjSpec.to_xml()``, which writes 6
significant digits and drops the hand load's inertial). Its parser ignores ``<dcmotor>`` (the
armature k^2 I_m is added here); the hand load is appended at the hand frame; the total mass is
compared with MuJoCo's rather than trusted.
"""

from __future__ import annotations

from typing import Any

import mujoco
import numpy as np

from bracemj import mjcompat
from bracemj.errors import ModelError
from bracemj.model import MOTORS, Arm, apply_scenario, compile_arm, load_spec, mjcf_dir
from bracemj.scenario import Scenario
from bracemj.validate.common import Check, Section, Table
from bracemj.validate.trace import Trace

#: Central differences with step EPS: truncation ~EPS^2 |f'''| ~ 1e-12 and round-off
#: ~1e-16 |f| / EPS ~ 1e-10 for O(1) kinematics; tolerances sit two orders above that.
EPS = 1e-6
FD_TOL = {"M": 1e-8, "bias": 1e-7, "jac": 1e-8, "jdot_qdot": 1e-8}

#: Two double-precision implementations of the same rigid-body algorithms: round-off
#: ~1e-15 x O(1-10) values; the issue asks for 1e-10.
PIN_TOL = 1e-10

#: Pinocchio's KKT solution against Eq. 1: 30 N x cond(KKT) (~1e3) x 1e-16 ~ 1e-11 N.
LAMBDA_TOL_N = 1e-9

#: Random states: this many, from this seed; angles uniform in [-pi, pi], velocities
#: normal with 1 rad/s spread.
N_STATES = {False: 25, True: 6}
SEED = 20240601


def mujoco_terms(arm: Arm, data: mujoco.MjData, q: np.ndarray, v: np.ndarray) -> dict[str, np.ndarray]:
    """M [kg m^2], bias [N m], elbow/hand Jacobians [m/rad] and Jdot qdot [m/s^2] from MuJoCo."""
    m = arm.model
    data.qpos[:], data.qvel[:] = q, v
    mujoco.mj_forward(m, data)
    out: dict[str, np.ndarray] = {"M": mjcompat.full_mass_matrix(m, data, np.zeros((m.nv, m.nv))),
                                  "bias": data.qfrc_bias.copy()}
    for name, site in (("elbow", arm.elbow_site), ("hand", arm.hand_site)):
        jac, jdot = np.zeros((3, m.nv)), np.zeros((3, m.nv))
        mjcompat.site_jacobian(m, data, jac, site)
        mjcompat.site_jacobian_dot(m, data, jdot, site)
        out[f"jac_{name}"] = jac
        out[f"jdot_qdot_{name}"] = jdot @ v
    return out


def _kinematics(arm: Arm, data: mujoco.MjData, q: np.ndarray) -> dict[str, np.ndarray]:
    m = arm.model
    data.qpos[:] = q
    mujoco.mj_kinematics(m, data)
    return {"sites": data.site_xpos[[arm.elbow_site, arm.hand_site]].copy(), "com": data.xipos.copy(),
            "rot": data.ximat.reshape(-1, 3, 3).copy()}


def _mass_from_kinematics(arm: Arm, data: mujoco.MjData, q: np.ndarray) -> np.ndarray:
    m = arm.model
    nv = m.nv
    k0 = _kinematics(arm, data, q)
    jc = np.zeros((m.nbody, 3, nv))
    jw = np.zeros((m.nbody, 3, nv))
    for j in range(nv):
        dq = np.zeros(nv)
        dq[j] = EPS
        kp, km = _kinematics(arm, data, q + dq), _kinematics(arm, data, q - dq)
        jc[:, :, j] = (kp["com"] - km["com"]) / (2 * EPS)
        rdot = (kp["rot"] - km["rot"]) / (2 * EPS)
        w = np.einsum("bij,bkj->bik", rdot, k0["rot"])  # skew(omega) = Rdot R^T
        jw[:, :, j] = np.stack([w[:, 2, 1], w[:, 0, 2], w[:, 1, 0]], axis=1)
    mass = np.zeros((nv, nv))
    for b in range(1, m.nbody):
        inertia = k0["rot"][b] @ np.diag(m.body_inertia[b]) @ k0["rot"][b].T
        mass += m.body_mass[b] * jc[b].T @ jc[b] + jw[b].T @ inertia @ jw[b]
    return mass + np.diag(reflected_armature(arm))


def reflected_armature(arm: Arm) -> np.ndarray:
    """k^2 I_m per joint from the motors' constants [kg m^2] (joint i is driven by motor i)."""
    ids = [mujoco.mj_name2id(arm.model, mujoco.mjtObj.mjOBJ_ACTUATOR, name) for name in MOTORS]
    consts = [mjcompat.dcmotor_constants(arm.model, i) for i in ids]
    return np.array([c["gear"] ** 2 * c["armature_kgm2"] for c in consts])


def _potential(arm: Arm, data: mujoco.MjData, q: np.ndarray) -> float:
    k = _kinematics(arm, data, q)
    return float(-np.sum(arm.model.body_mass[:, None] * k["com"] * arm.model.opt.gravity))


def _mujoco_mass(arm: Arm, data: mujoco.MjData, q: np.ndarray) -> np.ndarray:
    data.qpos[:] = q
    mujoco.mj_forward(arm.model, data)
    return mjcompat.full_mass_matrix(arm.model, data, np.zeros((arm.model.nv, arm.model.nv)))


def finite_difference_terms(arm: Arm, data: mujoco.MjData, q: np.ndarray, v: np.ndarray) -> dict[str, np.ndarray]:
    """The quantities of :func:`mujoco_terms` from differences of MuJoCo's kinematics."""
    nv = arm.model.nv
    out = {"M": _mass_from_kinematics(arm, data, q)}
    grav = np.zeros(nv)
    dvtmv = np.zeros(nv)
    jac = np.zeros((2, 3, nv))
    for i in range(nv):
        dq = np.zeros(nv)
        dq[i] = EPS
        grav[i] = (_potential(arm, data, q + dq) - _potential(arm, data, q - dq)) / (2 * EPS)
        mp, mm = _mujoco_mass(arm, data, q + dq), _mujoco_mass(arm, data, q - dq)
        dvtmv[i] = v @ (mp - mm) @ v / (2 * EPS)
        jac[:, :, i] = (_kinematics(arm, data, q + dq)["sites"] - _kinematics(arm, data, q - dq)["sites"]) / (2 * EPS)
    mdot = (_mujoco_mass(arm, data, q + EPS * v) - _mujoco_mass(arm, data, q - EPS * v)) / (2 * EPS)
    out["bias"] = mdot @ v - 0.5 * dvtmv + grav
    out["jac_elbow"], out["jac_hand"] = jac[0], jac[1]
    for name, site in (("elbow", arm.elbow_site), ("hand", arm.hand_site)):
        jp, jm = np.zeros((3, nv)), np.zeros((3, nv))
        for sign, dst in ((1.0, jp), (-1.0, jm)):
            data.qpos[:] = q + sign * EPS * v
            mujoco.mj_kinematics(arm.model, data)
            mujoco.mj_comPos(arm.model, data)
            mjcompat.site_jacobian(arm.model, data, dst, site)
        out[f"jdot_qdot_{name}"] = (jp - jm) @ v / (2 * EPS)
    return out


def random_states(nv: int, *, count: int) -> list[tuple[np.ndarray, np.ndarray]]:
    """Reproducible random (q [rad], qdot [rad/s]) pairs (see :data:`SEED`)."""
    rng = np.random.default_rng(SEED)
    return [(rng.uniform(-np.pi, np.pi, nv), rng.normal(0.0, 1.0, nv)) for _ in range(count)]


def _max_diff(a: list[dict[str, np.ndarray]], b: list[dict[str, np.ndarray]], key: str) -> float:
    keys = [k for k in a[0] if k == key or k.startswith(key + "_")]
    return float(max(np.max(np.abs(x[k] - y[k])) for x, y in zip(a, b, strict=True) for k in keys))


def pinocchio_available() -> str | None:
    """None when Pinocchio imports, else the reason it does not."""
    try:
        import pinocchio  # noqa: F401
    except ImportError as exc:
        return f"Pinocchio is not installed ({exc}); pip install 'bracemj[validation]'"
    return None


class PinocchioArm:
    """The arm parsed by Pinocchio from the scenario's MJCF, with the parser's gaps filled.

    Attributes:
        model: The pinocchio Model.
        data: Its Data.
        frames: Frame ids of the ``elbow`` and ``hand`` sites.
        parsed_mass_kg: Total mass as parsed, before the hand load is added back [kg].
    """

    def __init__(self, scenario: Scenario, arm: Arm) -> None:
        import pinocchio as pin

        self.pin = pin
        model = pin.buildModelFromMJCF(str(mjcf_dir() / "arm.xml"))
        self.frames = {name: model.getFrameId(name) for name in ("elbow", "hand")}
        self.parsed_mass_kg = float(sum(inertia.mass for inertia in model.inertias))
        if scenario.load_kg > 0.0:
            hand = model.frames[self.frames["hand"]]
            model.appendBodyToJoint(hand.parentJoint, pin.Inertia(scenario.load_kg, np.zeros(3), np.zeros((3, 3))),
                                    hand.placement)
        total = float(sum(inertia.mass for inertia in model.inertias))
        if abs(total - mjcompat.total_mass(arm.model)) > 1e-12:
            raise ModelError(f"Pinocchio parsed a total mass of {total:g} kg, MuJoCo has "
                             f"{mjcompat.total_mass(arm.model):g} kg")
        names = [model.names[j] for j in range(1, model.njoints)]
        if names != [arm.model.joint(j).name for j in range(arm.model.njnt)]:
            raise ModelError(f"Pinocchio's joint order {names} differs from MuJoCo's")
        model.armature = reflected_armature(arm)
        model.gravity.linear = np.array(arm.model.opt.gravity)
        self.model = model
        self.data = model.createData()

    def terms(self, q: np.ndarray, v: np.ndarray) -> dict[str, np.ndarray]:
        """The quantities of :func:`mujoco_terms` from Pinocchio's algorithms."""
        pin, model, data = self.pin, self.model, self.data
        mass = pin.crba(model, data, q)
        mass = np.triu(mass) + np.triu(mass, 1).T  # crba fills the upper triangle only
        out = {"M": mass, "bias": pin.nonLinearEffects(model, data, q, v).copy()}
        pin.computeJointJacobians(model, data, q)
        pin.forwardKinematics(model, data, q, v, np.zeros(model.nv))
        pin.updateFramePlacements(model, data)
        for name, fid in self.frames.items():
            out[f"jac_{name}"] = pin.getFrameJacobian(model, data, fid, pin.LOCAL_WORLD_ALIGNED)[:3].copy()
            out[f"jdot_qdot_{name}"] = np.array(
                pin.getFrameClassicalAcceleration(model, data, fid, pin.LOCAL_WORLD_ALIGNED).linear)
        return out

    def rigid_normal_force(self, q: np.ndarray, v: np.ndarray, tau: np.ndarray) -> float:
        """Normal force [N] of the rigid constraint z_2 = 0 from Pinocchio's KKT forward dynamics.

        Args:
            q: Joint angles [rad].
            v: Joint velocities [rad/s].
            tau: All non-constraint generalized forces except bias: actuator + passive [N m].
        """
        t = self.terms(q, v)
        jac = t["jac_elbow"][2:3]
        drift = t["jdot_qdot_elbow"][2:3]
        self.pin.forwardDynamics(self.model, self.data, q, v, tau, jac, drift)
        return float(self.data.lambda_c[0])


def run(*, quick: bool, trace: Trace) -> Section:
    """The dynamics family; ``trace`` (the braced sticking run) supplies states for the KKT check."""
    checks: list[Check] = []
    rows: list[tuple[Any, ...]] = []
    scenarios = (Scenario(), Scenario(load_kg=0.5))
    pin_reason = pinocchio_available()
    for sc in scenarios:
        arm = compile_arm(apply_scenario(load_spec(), sc))
        data = mujoco.MjData(arm.model)
        states = random_states(arm.model.nv, count=N_STATES[quick])
        mj = [mujoco_terms(arm, data, q, v) for q, v in states]
        fd = [finite_difference_terms(arm, data, q, v) for q, v in states]
        tag = f"load {sc.load_kg:g} kg"
        for key, unit in (("M", "kg m^2"), ("bias", "N m"), ("jac", "m/rad"), ("jdot_qdot", "m/s^2")):
            checks.append(Check(f"dynamics.fd.{key}.load_{sc.load_kg:g}", f"{tag}: max |MuJoCo - finite differences "
                                f"of MuJoCo's kinematics| of {key} over {len(states)} random states",
                                _max_diff(mj, fd, key), unit, tolerance=FD_TOL[key]))
        if pin_reason is None:
            pa = PinocchioArm(sc, arm)
            pn = [pa.terms(q, v) for q, v in states]
            rows.append((tag, pa.parsed_mass_kg, mjcompat.total_mass(arm.model)))
            for key, unit in (("M", "kg m^2"), ("bias", "N m"), ("jac", "m/rad"), ("jdot_qdot", "m/s^2")):
                checks.append(Check(f"dynamics.pin.{key}.load_{sc.load_kg:g}", f"{tag}: max |MuJoCo - Pinocchio| of "
                                    f"{key} over {len(states)} random states", _max_diff(mj, pn, key), unit,
                                    tolerance=PIN_TOL))
    if pin_reason is None:
        pa = PinocchioArm(trace.scenario, trace.arm)
        sel = np.flatnonzero(trace.in_contact)[:: max(1, int(trace.in_contact.sum()) // N_STATES[quick])]
        lam = np.array([pa.rigid_normal_force(trace.qpos_before[k], trace.qvel_before[k],
                                              trace.qfrc_actuator[k] + trace.qfrc_passive[k]) for k in sel])
        checks.append(Check("dynamics.pin.kkt_vs_eq1_N", f"max |Pinocchio's rigid constrained-dynamics force - "
                            f"Eq. 1's f_n| at {sel.size} states of the braced run (same applied torque)",
                            float(np.max(np.abs(lam - trace.f_eq1_N[sel]))), "N", tolerance=LAMBDA_TOL_N))
    explanation = (
        "MuJoCo's mass matrix (rotor inertia k^2 I_m included), bias forces, elbow and hand Jacobians and Jdot qdot "
        "are compared with finite differences of MuJoCo's own kinematics (positions only: the dynamics are "
        "rebuilt from Lagrange's equations) and with Pinocchio, at random states, for the arm without and with "
        "a 0.5 kg hand load.",
        "Pinocchio parses mjcf/arm.xml (MjSpec.to_xml() rounds to 6 digits and drops the hand load's inertial). Its "
        "MJCF parser ignores <dcmotor> (the armature k^2 I_m is set here from the motor constants); the hand load "
        "is appended at the hand frame; the total mass is asserted against MuJoCo's.",
        "This check found that the hand load sat 0.5 m beyond the hand (MjSpec's unset ipos); bracemj.model now "
        "places it at the hand.",
        "Pinocchio's rigid constrained forward dynamics (KKT, constraint z_2 = 0 with drift Jdot qdot) at states of "
        "the braced run, with MuJoCo's applied and passive torques, gives the same normal force as Eq. 1.",
    )
    tables = (Table("Total mass [kg]", ("model", "parsed by Pinocchio", "MuJoCo"), tuple(rows)),) if rows else ()
    return Section("dynamics", "Independent dynamics", explanation, tuple(checks), (), tables,
                   skipped=None if pin_reason is None else f"Pinocchio checks skipped: {pin_reason}")
