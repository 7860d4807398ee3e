"""What to run: a :class:`Case` (arm file, motors, trajectory, braces, gains), frozen and
validated, read from a TOML case file or built in Python.

A case file names the arm's MJCF, its actuated joints, the hand site and one ``[[brace]]``
table per braced point (see ``docs/cases.md`` for every key). The paper's Sec. 4.1 case is
the shipped case ``paper`` and the default of every command; :func:`shipped_cases` lists the
others. Every problem is a :class:`~bracemj.errors.CaseError` naming the key.
"""

from __future__ import annotations

import dataclasses
import difflib
import math
import tomllib
from collections.abc import Collection, Mapping
from pathlib import Path
from typing import Any, Literal

import numpy as np

from bracemj.core.files import cases_dir, mjcf_dir
from bracemj.core.plant import Corrections
from bracemj.core.sensors import Sensors
from bracemj.core.surfaces import SURFACES, Surface, perpendicular, point3, surface_from_dict, unit
from bracemj.core.tables import number as _number
from bracemj.errors import CaseError

#: Start of the energy window of Eqs. 32-33 and of every "after 3 s" figure [s].
SETTLE_TIME_S: float = 3.0

#: Below this tangential speed a brace counts as sticking and the sliding term K of Eq. 19 is
#: off (Eq. 6's slip direction is undefined at rest; MuJoCo's soft contact creeps at ~1e-4 m/s
#: while it sticks, see ``docs/validation.md``) [m/s].
STICK_SPEED_M_PER_S: float = 1e-3

#: Most physics steps one run may take (1e9 steps: 11.6 days of simulated time at h = 1 ms,
#: hours of wall time); a longer run is refused as a likely typo.
MAX_STEPS: int = 10**9

#: The default "not-tracking" bound for a circle of radius below it, a point target included [m].
HAND_ERROR_FLOOR_M: float = 0.01

#: Radius of the collision pad added at each braced site [m] (the surface geom is offset by it).
PAD_RADIUS_M: float = 0.005

ReducerSide = Literal["rotor", "joint"]

#: What the model does with a joint of the MJCF the case does not list: "lock" (the joint is
#: removed, its body fixed to its parent at q0) or "error" (refuse the model).
UNLISTED_JOINTS: dict[str, str] = {
    "lock": "held at q0: the joint is removed and its body fixed to its parent in the posture q0",
    "error": "refused: every dof of the model must be a listed joint",
}

#: The force laws of a brace (``[[brace]] force_law``), name -> what it sets.
FORCE_LAWS: dict[str, str] = {
    "normal": "the normal force at f_nd through Eq. 1 on the normal rows (the paper's law)",
    "contact": "the normal force at f_nd and the tangential force, held to its target within 0.8 mu f_nd, "
               "through Eq. 1 on the contact frame's rows the arm can move (planes only)",
}

#: No correction: the model is the MJCF as written.
IDENTITY = Corrections()
#: Ideal sensors: the controller reads the plant's state exactly, every physics step.
IDEAL = Sensors()

#: Keys of ``[model]`` that are the case's own (the braces' surfaces and friction, the hand load).
MODEL_REFUSED = ("surface_shift_m", "surface_tilt_deg", "friction", "load_kg")

#: The control laws a case may name, name -> what it is; the classes are in
#: :func:`bracemj.law.build.controller_class` (:func:`bracemj.law.build.register_controller`
#: adds one).
CONTROLLERS: dict[str, str] = {
    "paper": "the paper's law, Eqs. 23-25",
    "optimal": "the least copper loss per step that meets the same task and force rows",
}


def _text(value: Any, *, what: str) -> str:
    if not isinstance(value, str) or not value:
        raise CaseError(f"{what} must be a non-empty string, got {value!r}")
    return value


def did_you_mean(names: Collection[str], valid: Collection[str], *, prefix: str = "") -> str:
    """The closest-name hint for mistyped ``names`` (difflib's default closeness), e.g.
    ``"did you mean 'duration_s'?"``, or "" when none of them is close to a valid name.

    Args:
        names: The unknown names.
        valid: The valid names.
        prefix: A prefix every name shares (``"--"`` of options), left out of the comparison.
    """
    def bare(name: str) -> str:
        return name.removeprefix(prefix)

    stems = {bare(v): v for v in valid}
    pairs = [(name, difflib.get_close_matches(bare(name), sorted(stems), n=1)) for name in names]
    close = [(name, stems[match[0]]) for name, match in pairs if match]
    if not close:
        return ""
    if len(names) == 1:
        return f"did you mean {close[0][1]!r}?"
    return "did you mean " + ", ".join(f"{m!r} for {n!r}" for n, m in close) + "?"


def _unknown(values: Mapping[str, Any], valid: tuple[str, ...], *, where: str) -> None:
    unknown = sorted(set(values) - set(valid))
    if unknown:
        hint = did_you_mean(unknown, valid)
        raise CaseError(f"unknown key(s) {unknown} in {where}; {hint + ' ' if hint else ''}valid keys: "
                        f"{sorted(set(valid))}")


def _fields(cls: type) -> tuple[str, ...]:
    return tuple(f.name for f in dataclasses.fields(cls))


@dataclasses.dataclass(frozen=True)
class Motor:
    """One ``<dcmotor>`` (Eqs. 20-22); the defaults are the paper's Table 1.

    Attributes:
        resistance_ohm: Armature resistance R [Ohm].
        motorconst_Nm_per_A: Torque constant K = back-EMF constant [N m/A = V s/rad].
        inductance_H: Armature inductance L [H].
        gear: Reduction ratio k [-] (joint torque k K I).
        armature_kgm2: Rotor inertia I_m [kg m^2] (reflects as k^2 I_m).
        damping_Nms: Reducer viscous friction d_m [N m s/rad] (side: ``Case.reducer_friction_side``).
    """

    resistance_ohm: float = 0.6
    motorconst_Nm_per_A: float = 0.2
    inductance_H: float = 0.1
    gear: float = 3.0
    armature_kgm2: float = 1.64e-4
    damping_Nms: float = 0.1

    def __post_init__(self) -> None:
        for name in ("resistance_ohm", "motorconst_Nm_per_A", "inductance_H", "gear"):
            object.__setattr__(self, name, _number(getattr(self, name), what=f"motor.{name}", low=0, low_open=True))
        for name in ("armature_kgm2", "damping_Nms"):
            object.__setattr__(self, name, _number(getattr(self, name), what=f"motor.{name}", low=0))

    @property
    def voltage_gain_V_per_Nm(self) -> float:
        """K_v of Eq. 25: R / (k K) [V/(N m)], so the steady current at rest gives the commanded torque."""
        return self.resistance_ohm / (self.gear * self.motorconst_Nm_per_A)


#: The paper's motor (Table 1).
PAPER_MOTOR = Motor()


@dataclasses.dataclass(frozen=True)
class Trajectory:
    """The hand's circle (Eqs. 26-27) and the hand task's gains (Eq. 24).

    .. math::
        r_d(t) = c + \\rho\\,(\\cos\\omega t\\,u + \\sin\\omega t\\,v),\\qquad \\omega = 2\\pi/T_c,

    with u the unit projection onto the circle's plane of the world axis least aligned with
    its normal, and v = normal x u (for the paper's normal x: u = y, v = z, Eqs. 26-27).

    Attributes:
        center_m: Centre c [m].
        radius_m: Radius rho [m].
        period_s: Period T_c [s].
        normal: Normal of the circle's plane [-].
        kp_N_per_m: K_p of the hand task [N/m].
        kd_Ns_per_m: K_d of the hand task [N s/m].
        bandwidth_Hz: The hand task's bandwidth f [Hz]; given, K_p and K_d come from it and the
            task-space inertia at q0 (:func:`bracemj.law.gains.task_gains`) instead (None: K_p, K_d).
        damping_ratio: zeta with ``bandwidth_Hz`` [-].
        gravity_compensation: The hand task's torque also carries the model's bias h + g(q) + D q̇
            (gravity, the velocity terms and the joints' damping), unprojected; the force law
            corrects the braces' part (paper controller only; the paper's law: false).
    """

    center_m: tuple[float, float, float] = (0.0, 0.9, 0.5)
    radius_m: float = 0.2
    period_s: float = 10.0
    normal: tuple[float, float, float] = (1.0, 0.0, 0.0)
    kp_N_per_m: float = 300.0
    kd_Ns_per_m: float = 100.0
    bandwidth_Hz: float | None = None
    damping_ratio: float = 1.0
    gravity_compensation: bool = False

    def __post_init__(self) -> None:
        set_ = object.__setattr__
        set_(self, "center_m", point3(self.center_m, what="trajectory.center_m"))
        if not isinstance(self.gravity_compensation, bool):
            raise CaseError(f"trajectory.gravity_compensation must be true or false, got {self.gravity_compensation!r}")
        _bandwidth(self, what="trajectory")
        set_(self, "radius_m", _number(self.radius_m, what="trajectory.radius_m", low=0))
        set_(self, "period_s", _number(self.period_s, what="trajectory.period_s", low=0, low_open=True))
        set_(self, "normal", unit(self.normal, what="trajectory.normal"))
        set_(self, "kp_N_per_m", _number(self.kp_N_per_m, what="trajectory.kp_N_per_m", low=0))
        set_(self, "kd_Ns_per_m", _number(self.kd_Ns_per_m, what="trajectory.kd_Ns_per_m", low=0))

    @property
    def basis(self) -> tuple[np.ndarray, np.ndarray]:
        """(u, v): the circle's in-plane unit axes [-]."""
        n = np.asarray(self.normal)
        u = perpendicular(n)
        return u, np.cross(n, u)

    def points(self, t_s: np.ndarray) -> np.ndarray:
        """Target positions r_d(t) [m], shape (len(t), 3)."""
        u, v = self.basis
        w = 2.0 * math.pi / self.period_s
        t = np.asarray(t_s, dtype=float)[..., None]
        return np.asarray(self.center_m) + self.radius_m * (np.cos(w * t) * u + np.sin(w * t) * v)


@dataclasses.dataclass(frozen=True)
class Brace:
    """One braced point: a site on a surface under force control, held by a tangential task.

    Attributes:
        site: The braced site's name in the MJCF; with ``body``, the name of the site bracemj
            adds (a case file derives it, :meth:`point_name`).
        surface: Where it rests.
        force_N: Desired normal force f_nd [N] (>= 0).
        target_m: Where the tangential task holds it, on the surface [m].
        kp_N_per_m: Tangential task K_p [N/m].
        kd_Ns_per_m: Tangential task K_d [N s/m].
        friction: Coulomb friction mu of the surface in MuJoCo [-] (0: frictionless, condim 1).
        controller_friction: The controller's sliding coefficient K of Eq. 13 [-], 0 <= K < 1.
        stick_speed_m_per_s: Tangential speed below which the brace counts as sticking [m/s].
        body: A body of the MJCF: the braced point is a new site on it at ``offset_m`` (None:
            ``site`` is the MJCF's own site, or body origin).
        offset_m: The braced point in ``body``'s frame [m] (only with ``body``).
        force_law: One of :data:`FORCE_LAWS`: "normal" (the paper's) or "contact" (the normal
            and the tangential forces set, :mod:`bracemj.law.contact`).
        bandwidth_Hz: The tangential task's bandwidth f [Hz]; given, its K_p and K_d come from it
            and the task-space inertia at q0 (:func:`bracemj.law.gains.task_gains`) (None: K_p, K_d).
        damping_ratio: zeta with ``bandwidth_Hz`` [-].
    """

    site: str
    surface: Surface
    force_N: float
    target_m: tuple[float, float, float]
    kp_N_per_m: float = 150.0
    kd_Ns_per_m: float = 75.0
    friction: float = 0.5
    controller_friction: float = 0.0
    stick_speed_m_per_s: float = STICK_SPEED_M_PER_S
    body: str | None = None
    offset_m: tuple[float, float, float] | None = None
    force_law: str = "normal"
    bandwidth_Hz: float | None = None
    damping_ratio: float = 1.0

    def __post_init__(self) -> None:
        set_ = object.__setattr__
        w = f"brace {self.site!r}"
        _bandwidth(self, what=w)
        if self.force_law not in FORCE_LAWS:
            raise CaseError(f"{w} force_law must be one of {', '.join(map(repr, FORCE_LAWS))}, got {self.force_law!r}")
        set_(self, "site", _text(self.site, what="brace.site"))
        if self.body is not None:
            set_(self, "body", _text(self.body, what=f"{w} body"))
            set_(self, "offset_m", point3((0.0, 0.0, 0.0) if self.offset_m is None else self.offset_m,
                                          what=f"{w} offset_m"))
        elif self.offset_m is not None:
            raise CaseError(f"{w} offset_m needs body (the point is in that body's frame)")
        set_(self, "force_N", _number(self.force_N, what=f"{w} force_N", low=0))
        set_(self, "target_m", point3(self.target_m, what=f"{w} target_m"))
        set_(self, "kp_N_per_m", _number(self.kp_N_per_m, what=f"{w} kp_N_per_m", low=0))
        set_(self, "kd_Ns_per_m", _number(self.kd_Ns_per_m, what=f"{w} kd_Ns_per_m", low=0))
        set_(self, "friction", _number(self.friction, what=f"{w} friction", low=0))
        set_(self, "controller_friction", _number(self.controller_friction, what=f"{w} controller_friction",
                                                  low=0, high=1, high_open=True))
        set_(self, "stick_speed_m_per_s", _number(self.stick_speed_m_per_s, what=f"{w} stick_speed_m_per_s",
                                                  low=0, low_open=True))
        if self.force_law == "contact" and not self.surface.flat:
            raise CaseError(f"{w} force_law 'contact' takes a plane, got a {self.surface.kind}; use force_law 'normal'")
        if self.force_law == "contact" and self.controller_friction:
            raise CaseError(f"{w} force_law 'contact' holds the brace (it does not slide): controller_friction must "
                            f"be 0, got {self.controller_friction}")
        off = float(self.surface.value(np.asarray(self.target_m)))
        if abs(off) > 1e-6:
            raise CaseError(f"{w} target_m {list(self.target_m)} is {off:.4g} m off its {self.surface.kind}; "
                            "give a point on the surface (|C| <= 1e-6 m)")

    @staticmethod
    def point_name(body: str, offset_m: tuple[float, float, float]) -> str:
        """The site name of the point ``offset_m`` [m] of ``body``, as a case file's brace names it."""
        return f"{body}@({', '.join(f'{x:g}' for x in offset_m)})"

    def to_dict(self) -> dict[str, Any]:
        """The ``[[brace]]`` table of a case file (``body`` and ``offset_m`` instead of ``site``
        for a point of a link)."""
        point = {"site": self.site} if self.body is None else {"body": self.body, "offset_m": list(self.offset_m)}
        out = {**point, **self.surface.to_dict()}
        out.update({f: getattr(self, f) for f in _fields(Brace) if f not in ("site", "surface", "body", "offset_m")
                    and getattr(self, f) is not None})
        out["target_m"] = list(self.target_m)
        return out

    @classmethod
    def from_dict(cls, values: Mapping[str, Any], *, where: str) -> Brace:
        """A brace from its case-file table (surface keys inline, as in :meth:`to_dict`)."""
        surface_keys = {k for _, keys in SURFACES.values() for k in keys} | {"surface"}
        _unknown(values, (*_fields(Brace), *surface_keys), where=where)
        if ("site" in values) == ("body" in values):
            raise CaseError(f"{where} needs exactly one of 'site' (a site or body origin of the MJCF) or 'body' "
                            f"(with offset_m, a point of that body), got {'both' if 'site' in values else 'neither'}")
        for key in ("surface", "force_N", "target_m"):
            if key not in values:
                raise CaseError(f"{where} needs the key {key!r}")
        surface = surface_from_dict({k: v for k, v in values.items() if k in surface_keys}, where=where)
        rest = {k: v for k, v in values.items() if k in _fields(Brace) and k != "surface"}
        if "body" in values:
            if "offset_m" not in values:
                raise CaseError(f"{where} body {values['body']!r} needs offset_m (the point in the body's frame [m])")
            offset = point3(values["offset_m"], what=f"{where} offset_m")
            rest["site"] = cls.point_name(_text(values["body"], what=f"{where} body"), offset)
        return cls(surface=surface, **rest)


@dataclasses.dataclass(frozen=True)
class Posture:
    """Joint-space PD toward the initial posture, in the null space the other tasks leave.

    Attributes:
        kp_Nm_per_rad: Stiffness [N m/rad] (0: no posture task).
        kd_Nms_per_rad: Damping [N m s/rad].
    """

    kp_Nm_per_rad: float = 0.0
    kd_Nms_per_rad: float = 0.0

    def __post_init__(self) -> None:
        for name in _fields(Posture):
            object.__setattr__(self, name, _number(getattr(self, name), what=f"posture.{name}", low=0))

    @property
    def active(self) -> bool:
        """Whether the task adds anything."""
        return self.kp_Nm_per_rad > 0.0 or self.kd_Nms_per_rad > 0.0


#: The extra that installs everything (it names every optional package, so it is no hint).
_ALL_EXTRAS = "dev"


def install_hint(package: str) -> str:
    """How to install ``package``: through the bracemj extra that declares it (read from the
    installed bracemj's metadata, e.g. gymnasium -> ``.[pusher]``), else pip by name."""
    import importlib.metadata
    import re

    try:
        requirements = importlib.metadata.requires("bracemj") or []
    except importlib.metadata.PackageNotFoundError:
        requirements = []
    wanted = re.sub(r"[-_.]+", "-", package).lower()
    for req in requirements:
        match = re.match(r"^([A-Za-z0-9_.-]+).*;\s*extra\s*==\s*['\"]([^'\"]+)['\"]", req)
        if match and re.sub(r"[-_.]+", "-", match[1]).lower() == wanted and match[2] != _ALL_EXTRAS:
            return (f"install it with the {match[2]!r} extra: python -m pip install -e '.[{match[2]}]' in a checkout "
                    f"of bracemj, else python -m pip install 'bracemj[{match[2]}]'")
    return f"install it with: python -m pip install {package}"


@dataclasses.dataclass(frozen=True)
class JointDynamics:
    """A listed joint's own dry friction, viscous damping and armature, set in the model
    (instead of the MJCF's); None keeps the file's value. They add to the motor's reflected
    rotor inertia and reducer friction.

    Attributes:
        joint: A joint of the case's ``joints``.
        frictionloss_Nm: Dry (Coulomb) friction torque [N m] (N for a slide): MuJoCo's
            ``frictionloss`` (a constraint row, not a passive force).
        damping_Nms_per_rad: Viscous damping [N m s/rad] (N s/m for a slide).
        armature_kgm2: Armature, inertia added to the joint's diagonal [kg m^2] (kg for a slide).
    """

    joint: str
    frictionloss_Nm: float | None = None
    damping_Nms_per_rad: float | None = None
    armature_kgm2: float | None = None

    def __post_init__(self) -> None:
        object.__setattr__(self, "joint", _text(self.joint, what="joint_dynamics.joint"))
        for name in ("frictionloss_Nm", "damping_Nms_per_rad", "armature_kgm2"):
            if getattr(self, name) is not None:
                object.__setattr__(self, name, _number(getattr(self, name), what=f"joint_dynamics "
                                                       f"{self.joint!r} {name}", low=0))

    def to_dict(self) -> dict[str, Any]:
        """The ``[[joint_dynamics]]`` table (unset values left out)."""
        return {k: v for k, v in dataclasses.asdict(self).items() if v is not None}


def resolve_mjcf(value: str, *, base: Path | None) -> Path:
    """The MJCF (or URDF) path of a case: ``bracemj:FILE`` (the package's ``mjcf/``),
    ``PACKAGE:PATH`` (a file inside an installed Python package, or, for a distribution that
    installs data but no module of that name such as ``example-robot-data``, relative to the
    folder it is installed in), absolute, or relative to ``base``."""
    import importlib.metadata
    import importlib.util

    if ":" in value and not Path(value).is_absolute():
        package, rel = value.split(":", 1)
        if package == "bracemj":
            return mjcf_dir() / rel
        spec = importlib.util.find_spec(package) if package.isidentifier() else None
        if spec is not None and spec.submodule_search_locations:
            return Path(next(iter(spec.submodule_search_locations))) / rel
        try:
            return Path(str(importlib.metadata.distribution(package).locate_file(rel)))
        except importlib.metadata.PackageNotFoundError:
            raise CaseError(f"mjcf {value!r}: Python package {package!r} is not installed; "
                            f"{install_hint(package)}") from None
    path = Path(value)
    return path if path.is_absolute() or base is None else base / path


def _is_relative_file(value: str) -> bool:
    """Whether an ``mjcf`` value is a path relative to its case file (not ``PACKAGE:PATH``, not absolute)."""
    return not (":" in value or Path(value).is_absolute())


@dataclasses.dataclass(frozen=True)
class Case:
    """One simulation: the arm, its motors, the hand's circle, the braces and the run.

    Attributes:
        name: Short name (the case file's ``name``).
        mjcf: The arm's MJCF (arm or scene), as written in the case (see :func:`resolve_mjcf`).
        hand: Site of the hand task.
        joints: Actuated joints, in order (with ``unlisted_joints = "lock"`` the MJCF's other
            joints are locked at q0).
        duration_s: Simulated time T [s].
        trajectory: The hand's circle and gains.
        braces: The braced points (empty: a free arm).
        braced: False runs the same arm with no surfaces, v = K_v l (``--free``).
        load_kg: Point mass M at the hand [kg].
        timestep_s: Physics step h [s]; the controller runs every step.
        hand0_m: Initial hand position [m] (None: the trajectory's centre).
        q0_rad: Initial guess of the posture IK (picks the branch) [rad]; None: the model's
            first keyframe, else zeros.
        motors: One motor for every joint, or one per joint.
        reducer_friction_side: Where d_m acts: "rotor" (k^2 d_m at the joint) or "joint".
        gravity_m_per_s2: Gravity [m/s^2].
        posture: The posture task.
        pad_radius_m: Radius of each brace's collision pad [m].
        remove_bodies: Bodies of the MJCF (with their subtrees) to delete, e.g. loose objects.
        controller: The control law by name (:data:`CONTROLLERS`): "paper" (Eqs. 23-25).
        unlisted_joints: What happens to joints of the MJCF not in ``joints``
            (:data:`UNLISTED_JOINTS`): "lock" or "error".
        joint_dynamics: Dry friction, damping and armature of listed joints (unlisted: the MJCF's).
        hand_error_bound_m: A run whose hand error exceeds it after 3 s is "not-tracking" [m]
            (None: :attr:`hand_error_limit_m`'s default, the circle's radius).
        plant: How the robot the physics steps differs from the MJCF (``[plant]``; identity: the file).
        model: How the controller's model differs from the MJCF (``[model]``; identity: the file).
            Its surfaces, surface friction and hand load are the case's own (``[[brace]]``,
            ``load_kg``), so :data:`MODEL_REFUSED` keys are refused here.
        sensors: What the controller sees and when (``[sensors]``; default: the plant's state, exactly).
        robust: Identify the model from the sensors on the free arm first (:mod:`bracemj.engine.identify`),
            then run with the force observer and the integral correction of f_nd
            (:mod:`bracemj.engine.observer`) on the identified model.
        base_dir: Folder that a relative ``mjcf`` is relative to (the case file's).
    """

    name: str
    mjcf: str
    hand: str
    joints: tuple[str, ...]
    duration_s: float
    trajectory: Trajectory
    braces: tuple[Brace, ...] = ()
    braced: bool = True
    load_kg: float = 0.0
    timestep_s: float = 0.001
    hand0_m: tuple[float, float, float] | None = None
    q0_rad: tuple[float, ...] | None = None
    motors: tuple[Motor, ...] = (PAPER_MOTOR,)
    reducer_friction_side: ReducerSide = "rotor"
    gravity_m_per_s2: tuple[float, float, float] = (0.0, 0.0, -9.81)
    posture: Posture = Posture()
    pad_radius_m: float = PAD_RADIUS_M
    remove_bodies: tuple[str, ...] = ()
    controller: str = "paper"
    unlisted_joints: str = "lock"
    joint_dynamics: tuple[JointDynamics, ...] = ()
    hand_error_bound_m: float | None = None
    plant: Corrections = IDENTITY
    model: Corrections = IDENTITY
    sensors: Sensors = IDEAL
    robust: bool = False
    base_dir: Path | None = None

    def __post_init__(self) -> None:
        set_ = object.__setattr__
        set_(self, "name", _text(self.name, what="name"))
        set_(self, "mjcf", _text(self.mjcf, what="mjcf"))
        set_(self, "hand", _text(self.hand, what="hand"))
        if isinstance(self.joints, str) or not self.joints:
            raise CaseError(f"joints must be a non-empty list of joint names, got {self.joints!r}")
        set_(self, "joints", tuple(_text(j, what="joints[]") for j in self.joints))
        if len(set(self.joints)) != len(self.joints):
            raise CaseError(f"joints lists a joint twice: {list(self.joints)}")
        set_(self, "duration_s", _number(self.duration_s, what="duration_s", low=0, low_open=True))
        set_(self, "timestep_s", _number(self.timestep_s, what="timestep_s", low=0, low_open=True))
        if self.timestep_s > self.duration_s:
            raise CaseError(f"timestep_s must be <= duration_s ({self.duration_s:g} s), got {self.timestep_s:g}")
        if self.duration_s / self.timestep_s > MAX_STEPS:
            raise CaseError(f"duration_s / timestep_s must be <= {MAX_STEPS:.0e} steps, got "
                            f"{self.duration_s / self.timestep_s:.3g} ({self.duration_s:g} s at {self.timestep_s:g} s)")
        set_(self, "braces", tuple(self.braces))
        if not isinstance(self.braced, bool):
            raise CaseError(f"braced must be true or false, got {self.braced!r}")
        set_(self, "load_kg", _number(self.load_kg, what="load_kg", low=0))
        if self.hand0_m is not None:
            set_(self, "hand0_m", point3(self.hand0_m, what="hand0_m"))
        if self.q0_rad is not None:
            set_(self, "q0_rad", tuple(_number(x, what="q0_rad[]") for x in self.q0_rad))
            if len(self.q0_rad) != len(self.joints):
                raise CaseError(f"q0_rad has {len(self.q0_rad)} values; joints has {len(self.joints)}")
        set_(self, "motors", tuple(self.motors))
        if len(self.motors) not in (1, len(self.joints)):
            raise CaseError(f"motors: give one motor or one per joint ({len(self.joints)}), got {len(self.motors)}")
        if self.reducer_friction_side not in ("rotor", "joint"):
            raise CaseError(f"reducer_friction_side must be 'rotor' or 'joint', got {self.reducer_friction_side!r}")
        set_(self, "gravity_m_per_s2", point3(self.gravity_m_per_s2, what="gravity_m_per_s2"))
        set_(self, "pad_radius_m", _number(self.pad_radius_m, what="pad_radius_m", low=0, low_open=True))
        if isinstance(self.remove_bodies, str):
            raise CaseError(f"remove_bodies must be a list of body names, got {self.remove_bodies!r}")
        set_(self, "remove_bodies", tuple(_text(b, what="remove_bodies[]") for b in self.remove_bodies))
        if not isinstance(self.controller, str) or self.controller not in CONTROLLERS:
            raise CaseError(f"controller must be one of {sorted(CONTROLLERS)}, got {self.controller!r}")
        if self.controller != "paper" and self.trajectory.gravity_compensation:
            raise CaseError(f"trajectory.gravity_compensation is a term of the paper controller's hand task; "
                            f"controller {self.controller!r} sets its torques itself: set it false")
        if self.controller != "paper" and any(b.force_law != "normal" for b in self.braces):
            raise CaseError(f"force_law 'contact' is a stage of the paper controller; controller {self.controller!r} "
                            "sets its forces itself: use force_law 'normal'")
        if self.hand_error_bound_m is not None:
            set_(self, "hand_error_bound_m", _number(self.hand_error_bound_m, what="hand_error_bound_m", low=0,
                                                     low_open=True))
        if not isinstance(self.unlisted_joints, str) or self.unlisted_joints not in UNLISTED_JOINTS:
            raise CaseError(f"unlisted_joints must be one of {sorted(UNLISTED_JOINTS)}, got {self.unlisted_joints!r}")
        set_(self, "joint_dynamics", tuple(self.joint_dynamics))
        named = [d.joint for d in self.joint_dynamics]
        if len(set(named)) != len(named) or not set(named) <= set(self.joints):
            raise CaseError(f"joint_dynamics must name each joint of joints at most once; got {named}, "
                            f"joints: {list(self.joints)}")
        self._check_robot()
        sites = [b.site for b in self.braces]
        if len(set(sites)) != len(sites):
            raise CaseError(f"two braces name the same site: {sites}")
        if len(self.braces) >= len(self.joints):
            raise CaseError(f"{len(self.braces)} braces need more than {len(self.braces)} joints (p < n); "
                            f"the case has {len(self.joints)}")

    def _check_robot(self) -> None:
        """The ``[plant]``, ``[model]`` and ``[sensors]`` tables against the rest of the case."""
        for name, cls in (("plant", Corrections), ("model", Corrections), ("sensors", Sensors)):
            if not isinstance(getattr(self, name), cls):
                raise CaseError(f"{name} must be a {cls.__name__}, got {getattr(self, name)!r}")
        for key in MODEL_REFUSED:
            if getattr(self.model, key) != getattr(IDENTITY, key):
                raise CaseError(f"[model] {key}: the controller's surfaces, friction and load are the case's own "
                                f"([[brace]], load_kg); set the truth in [plant] {key}")
        for where, c in (("[plant]", self.plant), ("[model]", self.model)):
            c.joint_values("frictionloss_Nm", self.joints, where=where)
            c.joint_values("damping_Nms_per_rad", self.joints, where=where)
        self.plant.brace_frictions(self.braces)
        self.plant.brace_surfaces(self.braces)
        self.sensors.steps_per_period(self.timestep_s)
        if not isinstance(self.robust, bool):
            raise CaseError(f"robust must be true or false, got {self.robust!r}")
        if self.robust and self.controller != "paper":
            raise CaseError(f"robust = true corrects the paper law's f_nd; controller is {self.controller!r}")

    @property
    def model_is_plant(self) -> bool:
        """Whether the controller's model is the plant (no ``[plant]`` or ``[model]`` correction)."""
        return self.plant.is_identity and self.model.is_identity

    # --- derived -------------------------------------------------------------------------

    @property
    def hand_error_limit_m(self) -> float:
        """The hand error above which a run is "not-tracking" after 3 s [m]: ``hand_error_bound_m``,
        or by default the circle's radius (an error that large leaves no circle drawn), at least
        :data:`HAND_ERROR_FLOOR_M`."""
        if self.hand_error_bound_m is not None:
            return self.hand_error_bound_m
        return max(self.trajectory.radius_m, HAND_ERROR_FLOOR_M)

    @property
    def active_braces(self) -> tuple[Brace, ...]:
        """The braces under force control: all of them, or none for the free arm."""
        return self.braces if self.braced else ()

    @property
    def steps(self) -> int:
        """Number of physics steps, round(T / h)."""
        return max(1, round(self.duration_s / self.timestep_s))

    @property
    def initial_hand_m(self) -> tuple[float, float, float]:
        """Initial hand position [m]: ``hand0_m`` or the trajectory centre."""
        return self.trajectory.center_m if self.hand0_m is None else self.hand0_m

    def motor(self, i: int) -> Motor:
        """The motor of joint ``i``."""
        return self.motors[0] if len(self.motors) == 1 else self.motors[i]

    def mjcf_path(self) -> Path:
        """The resolved MJCF file."""
        return resolve_mjcf(self.mjcf, base=self.base_dir)

    def replace(self, **changes: Any) -> Case:
        """A copy with top-level fields changed (validated again)."""
        unknown = sorted(set(changes) - set(_fields(Case)))
        if unknown:
            hint = did_you_mean(unknown, _fields(Case))
            raise CaseError(f"unknown case fields {unknown}; {hint + ' ' if hint else ''}valid: "
                            f"{sorted(_fields(Case))}")
        return dataclasses.replace(self, **changes)

    def replace_brace(self, index: int, **changes: Any) -> Case:
        """A copy with brace ``index``'s fields changed."""
        if not 0 <= index < len(self.braces):
            raise CaseError(f"brace index {index} out of range; the case has {len(self.braces)} braces")
        braces = list(self.braces)
        braces[index] = dataclasses.replace(braces[index], **changes)
        return self.replace(braces=tuple(braces))

    def replace_trajectory(self, **changes: Any) -> Case:
        """A copy with trajectory fields changed."""
        return self.replace(trajectory=dataclasses.replace(self.trajectory, **changes))

    # --- case files ----------------------------------------------------------------------

    def to_dict(self) -> dict[str, Any]:
        """The case-file form, JSON- and TOML-ready; :meth:`from_dict` (with the case's
        ``base_dir`` for an ``mjcf`` relative to its case file) rebuilds the case. ``mjcf`` is
        as the case file wrote it (``bracemj:scene.xml``, ``PACKAGE:PATH`` or a path), not this
        machine's resolved path; a path relative to the case file comes with ``case_dir``, that
        file's folder, so that :meth:`from_dict` finds it from any working folder."""
        out: dict[str, Any] = {
            "name": self.name, "mjcf": self.mjcf, "hand": self.hand, "joints": list(self.joints),
            "duration_s": self.duration_s, "braced": self.braced, "load_kg": self.load_kg,
            "timestep_s": self.timestep_s, "reducer_friction_side": self.reducer_friction_side,
            "gravity_m_per_s2": list(self.gravity_m_per_s2), "pad_radius_m": self.pad_radius_m,
            "remove_bodies": list(self.remove_bodies), "controller": self.controller,
            "unlisted_joints": self.unlisted_joints, "joint_dynamics": [d.to_dict() for d in self.joint_dynamics],
            "trajectory": {f: _plain(getattr(self.trajectory, f)) for f in _fields(Trajectory)
                           if getattr(self.trajectory, f) is not None},
            "brace": [b.to_dict() for b in self.braces],
            "posture": dataclasses.asdict(self.posture),
            "motor": ([dataclasses.asdict(m) for m in self.motors] if len(self.motors) > 1
                      else dataclasses.asdict(self.motors[0])),
        }
        if self.base_dir is not None and _is_relative_file(self.mjcf):
            out["case_dir"] = str(self.base_dir)  # where that relative mjcf is found (from_dict reads it)
        for name in ("plant", "model"):
            if not getattr(self, name).is_identity:
                out[name] = getattr(self, name).to_dict()
        if self.sensors != IDEAL:
            out["sensors"] = self.sensors.to_dict()
        if self.robust:
            out["robust"] = True
        if self.hand0_m is not None:
            out["hand0_m"] = list(self.hand0_m)
        if self.q0_rad is not None:
            out["q0_rad"] = list(self.q0_rad)
        if self.hand_error_bound_m is not None:
            out["hand_error_bound_m"] = self.hand_error_bound_m
        return out

    @classmethod
    def from_dict(cls, values: Mapping[str, Any], *, base_dir: Path | None = None) -> Case:
        """A case from a case file's tables (see ``docs/cases.md``), or from :meth:`to_dict`'s
        form, whose ``case_dir`` (a relative mjcf's folder) is the default ``base_dir``.

        Raises:
            CaseError: An unknown or missing key, a wrong type or an out-of-range value.
        """
        top = (*(f for f in _fields(Case) if f not in ("braces", "motors", "base_dir")), "brace", "motor")
        # case_dir: the folder to_dict adds for a relative mjcf (summary.json), not a case-file key
        _unknown({k: v for k, v in values.items() if k != "case_dir"}, top, where="the case")
        for key in ("name", "mjcf", "hand", "joints", "duration_s", "trajectory"):
            if key not in values:
                raise CaseError(f"the case needs the key {key!r}")
        tables = ("trajectory", "brace", "motor", "posture", "joint_dynamics", "plant", "model", "sensors",
                  "case_dir")
        kw = {k: values[k] for k in values if k not in tables}
        for name in ("plant", "model"):
            if name in values:
                kw[name] = Corrections.from_dict(values[name], where=f"[{name}]")
        if "sensors" in values:
            kw["sensors"] = Sensors.from_dict(values["sensors"])
        if base_dir is None and "case_dir" in values:
            base_dir = Path(_text(values["case_dir"], what="case_dir"))
        kw["trajectory"] = _table(Trajectory, values["trajectory"], where="[trajectory]")
        braces = values.get("brace", [])
        if not isinstance(braces, list):
            raise CaseError(f"brace must be an array of tables ([[brace]]), got {type(braces).__name__}")
        kw["braces"] = tuple(Brace.from_dict(_mapping(b, where=f"[[brace]] #{i + 1}"), where=f"[[brace]] #{i + 1}")
                             for i, b in enumerate(braces))
        if "posture" in values:
            kw["posture"] = _table(Posture, values["posture"], where="[posture]")
        if "motor" in values:
            motor = values["motor"]
            tables = motor if isinstance(motor, list) else [motor]
            kw["motors"] = tuple(_table(Motor, m, where="[motor]") for m in tables)
        dynamics = values.get("joint_dynamics", [])
        if not isinstance(dynamics, list):
            raise CaseError(f"joint_dynamics must be an array of tables ([[joint_dynamics]]), got {dynamics!r}")
        kw["joint_dynamics"] = tuple(_table(JointDynamics, d, where="[[joint_dynamics]]") for d in dynamics)
        for key in ("joints", "q0_rad", "remove_bodies"):
            if key in kw and not isinstance(kw[key], list):
                raise CaseError(f"{key} must be a list, got {kw[key]!r}")
        return cls(base_dir=base_dir, **kw)

    @classmethod
    def from_toml(cls, path: str | Path) -> Case:
        """Read a case file.

        Raises:
            CaseError: The file is missing, is not TOML, or describes a bad case.
        """
        path = Path(path)
        if not path.is_file():
            raise CaseError(f"case file not found: {path}")
        try:
            values = tomllib.loads(path.read_text())
        except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
            raise CaseError(f"case file {path} is not valid TOML: {exc}") from None
        try:
            return cls.from_dict(values, base_dir=path.resolve().parent)
        except CaseError as exc:
            raise CaseError(f"case file {path}: {exc}") from None


def _bandwidth(table: Any, *, what: str) -> None:
    """Check ``bandwidth_Hz`` (None or > 0) and ``damping_ratio`` (> 0) of a frozen table in place."""
    set_ = object.__setattr__
    if table.bandwidth_Hz is not None:
        set_(table, "bandwidth_Hz", _number(table.bandwidth_Hz, what=f"{what} bandwidth_Hz", low=0, low_open=True))
    set_(table, "damping_ratio", _number(table.damping_ratio, what=f"{what} damping_ratio", low=0, low_open=True))


def _plain(value: Any) -> Any:
    return list(value) if isinstance(value, tuple) else value


def _mapping(value: Any, *, where: str) -> Mapping[str, Any]:
    if not isinstance(value, Mapping):
        raise CaseError(f"{where} must be a table, got {value!r}")
    return value


def _table(cls: type, value: Any, *, where: str) -> Any:
    values = _mapping(value, where=where)
    _unknown(values, _fields(cls), where=where)
    required = [f.name for f in dataclasses.fields(cls) if f.init and f.default is dataclasses.MISSING
                and f.default_factory is dataclasses.MISSING]
    missing = [k for k in required if k not in values]
    if missing:
        raise CaseError(f"{where} needs the key(s) {missing}; it has {sorted(values)}")
    return cls(**values)


def shipped_cases() -> dict[str, Path]:
    """Shipped case files by name."""
    return {p.stem: p for p in sorted(cases_dir().glob("*.toml"), key=lambda p: p.stem)}


def load_case(name_or_path: str | Path = "paper") -> Case:
    """A shipped case by name (see :func:`shipped_cases`) or any case file by path.

    Raises:
        CaseError: Neither a shipped case nor an existing file; the message lists the names.
    """
    shipped = shipped_cases()
    if str(name_or_path) in shipped:
        return Case.from_toml(shipped[str(name_or_path)])
    path = Path(name_or_path)
    if path.suffix == ".toml" or path.exists():
        return Case.from_toml(path)
    hint = did_you_mean([str(name_or_path)], shipped)
    raise CaseError(f"no shipped case named {str(name_or_path)!r} and no such file; {hint + ' ' if hint else ''}"
                    f"shipped cases: {sorted(shipped)}")


def paper_case() -> Case:
    """The paper's Sec. 4.1 braced case (the shipped case ``paper``)."""
    return load_case("paper")
