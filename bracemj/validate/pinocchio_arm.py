"""The case's arm in Pinocchio, parsed from the case's own MJCF file, with what Pinocchio's MJCF
parser leaves out put back and said so (:attr:`PinocchioArm.notes`).

Pinocchio reads the user's file itself, not ``MjSpec.to_xml()`` (which writes 6 significant
digits). What Pinocchio 4.1's parser does not take, and what is done about it:

- ``<include>``: not followed (a scene that includes its arm fails to parse); the includes are
  inlined into a temporary copy first, the ``<worldbody>`` sections merged;
- actuators: not part of a Pinocchio model, so the ``<dcmotor>`` rotor inertia k^2 I_m is
  added to the armature from the case's motor table (joint armature of the file is parsed; if
  it were not, it is taken from MuJoCo's ``dof_armature`` and said so);
- what bracemj adds to the model: the hand load (appended at the hand frame), the pads
  (massless) and the surfaces (world geoms) need nothing;
- gravity is set from the case.

The total mass and the joint names are compared with MuJoCo's rather than trusted.
"""

from __future__ import annotations

import tempfile
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np

from bracemj import mjcompat
from bracemj.case import Case
from bracemj.errors import BracemjError
from bracemj.model import Arm

#: Total masses parsed by Pinocchio and compiled by MuJoCo must agree to round-off [kg].
MASS_TOL_KG = 1e-9

#: Asset folders of an inlined copy are made absolute (it is written elsewhere).
_ASSET_DIRS = ("meshdir", "texturedir", "assetdir")


class PinocchioUnusable(BracemjError):
    """Pinocchio cannot stand in for MuJoCo on this arm (the message says why)."""


def pinocchio_available() -> str | None:
    """None when Pinocchio imports, else the reason it does not."""
    try:
        import pinocchio  # noqa: F401
    except ImportError as exc:
        return f"Pinocchio is not installed ({exc}); pip install 'bracemj[validation]'"
    return None


def _inline(element: ET.Element, base: Path) -> bool:
    """Replace every ``<include file=...>`` below ``element`` by the included file's children."""
    found = False
    for child in list(element):
        if child.tag == "include":
            path = base / child.get("file", "")
            sub = ET.parse(path).getroot()
            _inline(sub, path.parent)
            at = list(element).index(child)
            element.remove(child)
            for j, grandchild in enumerate(list(sub)):
                element.insert(at + j, grandchild)
            found = True
        else:
            found = _inline(child, base) or found
    return found


def flat_mjcf(path: Path, folder: Path) -> tuple[Path, bool]:
    """The MJCF Pinocchio can read: ``path`` itself, or a copy in ``folder`` with its includes
    inlined, its ``<worldbody>`` sections merged and its asset folders absolute.

    Returns:
        (file to parse, whether includes were inlined).
    """
    root = ET.parse(path).getroot()
    if not _inline(root, path.parent):
        return path, False
    worldbodies = root.findall("worldbody")
    for extra in worldbodies[1:]:
        worldbodies[0].extend(list(extra))
        root.remove(extra)
    for compiler in root.findall("compiler"):
        for key in _ASSET_DIRS:
            compiler.set(key, str(path.parent / compiler.get(key, "")))
    out = folder / path.name
    ET.ElementTree(root).write(out)
    return out, True


class PinocchioArm:
    """The case's arm as Pinocchio parses it, in MuJoCo's dof order.

    Attributes:
        model: The pinocchio Model.
        data: Its Data.
        frames: Frame id of each site (the hand, then the braced sites).
        parsed_mass_kg: Total mass as parsed, before the hand load is added [kg].
        notes: What the parser left out and how it was put back, one sentence each.
    """

    def __init__(self, case: Case, arm: Arm, *, rotor_armature_kgm2: np.ndarray) -> None:
        """Parse and complete the model.

        Args:
            case: The case (its MJCF, joints, sites, load, gravity).
            arm: Its compiled MuJoCo model (dof order, masses and joint armature to compare).
            rotor_armature_kgm2: k^2 I_m per dof in MuJoCo's order [kg m^2].

        Raises:
            PinocchioUnusable: The file does not parse, or joints, sites or mass differ.
        """
        import pinocchio as pin

        self.pin = pin
        self.case = case
        m = arm.model
        with tempfile.TemporaryDirectory(prefix="bracemj-pin-") as tmp:
            source, inlined = flat_mjcf(case.mjcf_path(), Path(tmp))
            try:
                model = pin.buildModelFromMJCF(str(source))
            except (RuntimeError, ValueError) as exc:
                raise PinocchioUnusable(f"Pinocchio cannot parse {case.mjcf_path()}: {exc}") from None
        notes = [f"Pinocchio parsed {case.mjcf_path().name}"
                 + (" with its <include>s inlined (its parser does not follow them)." if inlined else ".")]
        names = [model.names[j] for j in range(1, model.njoints)]
        if sorted(names) != sorted(case.joints) or any(model.joints[j].nv != 1 for j in range(1, model.njoints)):
            raise PinocchioUnusable(f"Pinocchio's joints {names} are not the case's one-dof joints {list(case.joints)}")
        jid = {model.names[j]: j for j in range(1, model.njoints)}
        mj_names = [m.joint(int(m.dof_jntid[d])).name for d in range(m.nv)]
        self.iv = np.array([model.joints[jid[n]].idx_v for n in mj_names])
        self.iq = np.array([model.joints[jid[n]].idx_q for n in mj_names])
        sites = (case.hand, *(b.site for b in case.braces))
        missing = [s for s in sites if not model.existFrame(s)]
        if missing:
            raise PinocchioUnusable(f"Pinocchio has no frame for the site(s) {missing}")
        self.frames = {s: model.getFrameId(s) for s in sites}
        self.parsed_mass_kg = float(sum(inertia.mass for inertia in model.inertias))
        if case.load_kg > 0.0:
            hand = model.frames[self.frames[case.hand]]
            model.appendBodyToJoint(hand.parentJoint, pin.Inertia(case.load_kg, np.zeros(3), np.zeros((3, 3))),
                                    hand.placement)
            notes.append(f"The hand load ({case.load_kg:g} kg, added by bracemj) is appended at the hand frame.")
        total = float(sum(inertia.mass for inertia in model.inertias))
        if abs(total - mjcompat.total_mass(m)) > MASS_TOL_KG:
            raise PinocchioUnusable(f"Pinocchio's total mass is {total:.12g} kg, MuJoCo's {mjcompat.total_mass(m):.12g}"
                                    " kg")
        file_armature = np.array(m.dof_armature)
        if not np.array_equal(np.asarray(model.armature)[self.iv], file_armature):
            notes.append("Joint armature was not parsed; it is set from MuJoCo's dof_armature.")
        armature = np.zeros(model.nv)
        armature[self.iv] = file_armature + rotor_armature_kgm2
        model.armature = armature
        notes.append("Actuators are not part of a Pinocchio model: the <dcmotor> rotor inertia k^2 I_m is added to "
                     "the armature from the case's motor table; the pads (massless) and the surfaces need nothing.")
        model.gravity.linear = np.array(case.gravity_m_per_s2)
        self.model = model
        self.data = model.createData()
        self.notes = tuple(notes)

    def _q(self, q: np.ndarray) -> np.ndarray:
        out = np.zeros(self.model.nq)
        out[self.iq] = q
        return out

    def _v(self, v: np.ndarray) -> np.ndarray:
        out = np.zeros(self.model.nv)
        out[self.iv] = v
        return out

    def terms(self, q: np.ndarray, v: np.ndarray) -> dict[str, np.ndarray]:
        """M [kg m^2], bias [N m], each site's Jacobian [m/rad] and Jdot qdot [m/s^2] from
        Pinocchio's algorithms, in MuJoCo's dof order (the keys of
        :func:`bracemj.validate.dynamics.mujoco_terms`)."""
        pin, model, data = self.pin, self.model, self.data
        qp, vp, iv = self._q(q), self._v(v), self.iv
        mass = pin.crba(model, data, qp)
        mass = np.triu(mass) + np.triu(mass, 1).T  # crba fills the upper triangle only
        out = {"M": mass[np.ix_(iv, iv)], "bias": pin.nonLinearEffects(model, data, qp, vp)[iv].copy()}
        pin.computeJointJacobians(model, data, qp)
        pin.forwardKinematics(model, data, qp, vp, np.zeros(model.nv))
        pin.updateFramePlacements(model, data)
        for name, fid in self.frames.items():
            out[f"jac_{name}"] = pin.getFrameJacobian(model, data, fid, pin.LOCAL_WORLD_ALIGNED)[:3, iv].copy()
            out[f"jdot_qdot_{name}"] = np.array(
                pin.getFrameClassicalAcceleration(model, data, fid, pin.LOCAL_WORLD_ALIGNED).linear)
            out[f"pos_{name}"] = np.array(data.oMf[fid].translation)
        return out

    def rigid_normal_forces(self, q: np.ndarray, v: np.ndarray, tau: np.ndarray) -> np.ndarray:
        """Normal forces [N] of the rigid constraints C_i(r_i(q)) = 0 of the case's braces from
        Pinocchio's KKT forward dynamics (normals, curvature and drift from Pinocchio's kinematics).

        Args:
            q: Joint positions [rad] (MuJoCo's order).
            v: Joint velocities [rad/s].
            tau: Every non-constraint generalized force except bias: actuator + passive [N m].
        """
        t = self.terms(q, v)
        rows, drift = [], []
        for b in self.case.braces:
            pos, jac = t[f"pos_{b.site}"], t[f"jac_{b.site}"]
            nrm = b.surface.normal_at(pos)
            rows.append(nrm @ jac)
            drift.append(nrm @ t[f"jdot_qdot_{b.site}"] + b.surface.curvature_term(pos, jac @ v))
        jc = np.zeros((len(rows), self.model.nv))
        jc[:, self.iv] = np.array(rows)
        self.pin.forwardDynamics(self.model, self.data, self._q(q), self._v(v), self._v(tau), jc, np.array(drift))
        return np.array(self.data.lambda_c)

