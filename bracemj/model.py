"""Loading ``mjcf/`` and the scenario's edits through ``mujoco.MjSpec``: hand load, table
on/off, table friction, reducer-friction side and time step. No file is ever edited."""

from __future__ import annotations

import dataclasses
import hashlib
from pathlib import Path

import mujoco
import numpy as np

from bracemj import mjcompat
from bracemj.errors import ModelError
from bracemj.scenario import LINK_LENGTHS_M, Scenario

#: Names the code relies on, checked when a model is built.
JOINTS = ("joint1", "joint2", "joint3", "joint4")
MOTORS = ("motor1", "motor2", "motor3", "motor4")
SENSORS = ("q1", "q2", "q3", "q4", "qdot1", "qdot2", "qdot3", "qdot4", "elbow_pos", "hand_pos", "elbow_contact")


def mjcf_dir() -> Path:
    """The folder holding ``arm.xml`` and ``scene.xml`` (installed copy first, then the source tree)."""
    here = Path(__file__).resolve().parent
    for candidate in (here / "mjcf", here.parent / "mjcf"):
        if (candidate / "scene.xml").is_file():
            return candidate
    raise ModelError(f"mjcf/scene.xml not found next to the package ({here}); reinstall bracemj")


def load_spec(path: Path | None = None) -> mujoco.MjSpec:
    """Parse the scene (default ``mjcf/scene.xml``) into an editable spec.

    Raises:
        ModelError: The file is missing or does not parse.
    """
    path = mjcf_dir() / "scene.xml" if path is None else Path(path)
    if not path.is_file():
        raise ModelError(f"model file not found: {path}")
    try:
        return mujoco.MjSpec.from_file(str(path))
    except ValueError as exc:
        raise ModelError(f"cannot parse {path}: {exc}") from None


_PLURAL = {"site": "sites", "body": "bodies", "geom": "geoms", "actuator": "actuators"}


def _named(kind: str, spec: mujoco.MjSpec, name: str):
    """The spec element of a kind ("site", "body", ...) by name, or a ModelError listing names."""
    obj = getattr(spec, kind)(name)
    if obj is None:
        valid = sorted(o.name for o in getattr(spec, _PLURAL[kind]) if o.name)
        raise ModelError(f"no {kind} named {name!r} in the model; valid names: {valid}")
    return obj


def apply_scenario(spec: mujoco.MjSpec, scenario: Scenario) -> mujoco.MjSpec:
    """Edit ``spec`` in place for ``scenario`` and return it.

    - hand load M: a point mass body ``hand_load`` at the hand site (none when M = 0);
    - free arm: the table geom is removed;
    - table friction mu on the table geom (the pad's friction is 0, and MuJoCo takes the
      max); mu = 0 makes both geoms condim 1 (frictionless normal contact);
    - reducer friction d_m on the rotor side (actuator damping d_m, reflected k^2 d_m) or on
      the joint side (actuator damping d_m / k^2, reflected d_m);
    - time step h.
    """
    spec.option.timestep = scenario.timestep_s
    hand = _named("site", spec, "hand")
    if scenario.load_kg > 0.0:
        load = _named("body", spec, "link4").add_body(name="hand_load", pos=list(hand.pos))
        load.mass = scenario.load_kg
        load.ipos = [0.0, 0.0, 0.0]  # the mass sits at the body's origin, the hand (MjSpec's unset ipos misplaces it)
        load.inertia = [0.0, 0.0, 0.0]
        load.explicitinertial = True
    table = _named("geom", spec, "table")
    pad = _named("geom", spec, "elbow_pad")
    if not scenario.braced:
        spec.delete(table)
    else:
        table.friction[0] = scenario.table_friction
        if scenario.table_friction == 0.0:
            table.condim = 1
            pad.condim = 1
    if scenario.reducer_friction_side == "joint":
        for name in MOTORS:
            motor = _named("actuator", spec, name)
            motor.damping[0] = motor.damping[0] / motor.gear[0] ** 2
    return spec


@dataclasses.dataclass(frozen=True)
class Arm:
    """A compiled model and what the loop needs to know about it.

    Attributes:
        model: The compiled MjModel.
        xml_sha256: Hash of the edited spec's XML (identifies the model in caches).
        elbow_site: Site id of the elbow (tip of link 2).
        hand_site: Site id of the hand (tip of link 4).
        pad_geom: Geom id of the elbow pad.
        table_geom: Geom id of the table, -1 for the free arm.
        resistance_ohm: R per motor [Ohm].
        motorconst_Nm_per_A: K per motor [N m/A].
        inductance_H: L per motor [H].
        gear: Reduction ratio k per motor [-].
        sensor_slices: Name -> slice of ``data.sensordata``.
    """

    model: mujoco.MjModel
    xml_sha256: str
    elbow_site: int
    hand_site: int
    pad_geom: int
    table_geom: int
    resistance_ohm: np.ndarray
    motorconst_Nm_per_A: np.ndarray
    inductance_H: np.ndarray
    gear: np.ndarray
    sensor_slices: dict[str, slice]

    @property
    def voltage_gain_V_per_Nm(self) -> np.ndarray:
        """K_v of Eq. 25 per motor: R / (k K) [V/(N m)], so that the steady current at rest
        delivers the commanded joint torque (k K I = k K v / R = tau)."""
        return self.resistance_ohm / (self.gear * self.motorconst_Nm_per_A)


def compile_arm(spec: mujoco.MjSpec) -> Arm:
    """Compile an (edited) spec and collect ids, motor constants and sensor slices.

    Raises:
        ModelError: Compilation fails, a required name is missing, or the link lengths differ
            from :data:`bracemj.scenario.LINK_LENGTHS_M`.
    """
    try:
        model = spec.compile()
    except ValueError as exc:
        raise ModelError(f"model does not compile: {exc}") from None
    xml = spec.to_xml()

    def ident(kind: mujoco.mjtObj, name: str) -> int:
        i = mujoco.mj_name2id(model, kind, name)
        if i < 0:
            raise ModelError(f"the model has no {kind.name[6:].lower()} named {name!r}")
        return i

    for name in JOINTS:
        ident(mujoco.mjtObj.mjOBJ_JOINT, name)
    motors = [ident(mujoco.mjtObj.mjOBJ_ACTUATOR, name) for name in MOTORS]
    consts = [mjcompat.dcmotor_constants(model, i) for i in motors]
    slices = {}
    for name in SENSORS:
        i = ident(mujoco.mjtObj.mjOBJ_SENSOR, name)
        adr, dim = int(model.sensor_adr[i]), int(model.sensor_dim[i])
        slices[name] = slice(adr, adr + dim)
    lengths = [float(np.linalg.norm(model.body_pos[ident(mujoco.mjtObj.mjOBJ_BODY, f"link{j}")])) for j in (2, 3, 4)]
    hand_site = ident(mujoco.mjtObj.mjOBJ_SITE, "hand")
    lengths.append(float(np.linalg.norm(model.site_pos[hand_site])))
    if not np.allclose(lengths, LINK_LENGTHS_M[1:] + LINK_LENGTHS_M[:1], rtol=0, atol=1e-12):
        raise ModelError(f"link lengths in the MJCF are {lengths} m; the scenario assumes {LINK_LENGTHS_M} m")
    table = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, "table")
    return Arm(
        model=model,
        xml_sha256=hashlib.sha256(xml.encode()).hexdigest(),
        elbow_site=ident(mujoco.mjtObj.mjOBJ_SITE, "elbow"),
        hand_site=hand_site,
        pad_geom=ident(mujoco.mjtObj.mjOBJ_GEOM, "elbow_pad"),
        table_geom=table,
        resistance_ohm=np.array([c["resistance_ohm"] for c in consts]),
        motorconst_Nm_per_A=np.array([c["motorconst_Nm_per_A"] for c in consts]),
        inductance_H=np.array([c["inductance_H"] for c in consts]),
        gear=np.array([c["gear"] for c in consts]),
        sensor_slices=slices,
    )


def build_model(scenario: Scenario, *, scene: Path | None = None) -> Arm:
    """The compiled arm for ``scenario`` (from ``scene``, default ``mjcf/scene.xml``)."""
    return compile_arm(apply_scenario(load_spec(scene), scenario))


def initial_data(arm: Arm, scenario: Scenario, *, data: mujoco.MjData | None = None) -> mujoco.MjData:
    """MjData at the scenario's initial posture, zero velocity and zero current, t = 0, forwarded.

    Args:
        arm: The compiled model.
        scenario: Gives the initial posture.
        data: An MjData of ``arm.model`` to reset in place (default: a new one).
    """
    if data is None:
        data = mujoco.MjData(arm.model)
    else:
        mujoco.mj_resetData(arm.model, data)
    data.qpos[:] = scenario.initial_q()
    mujoco.mj_forward(arm.model, data)
    return data
