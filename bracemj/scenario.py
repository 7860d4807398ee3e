"""What to run: one frozen, validated dataclass whose defaults are the paper's Sec. 4.1 case."""

from __future__ import annotations

import dataclasses
import math
from typing import Any, Literal

from bracemj.errors import ScenarioError
from bracemj.kinematics import initial_posture

#: Link lengths l_1..l_4 of the paper's arm [m] (Sec. 4); the MJCF carries the same numbers
#: and :func:`bracemj.model.build_model` checks that they agree.
LINK_LENGTHS_M: tuple[float, float, float, float] = (0.5, 0.5, 0.5, 0.5)

#: Start of the energy window of Eqs. 32-33 and of every "after 3 s" figure [s].
SETTLE_TIME_S: float = 3.0

ReducerSide = Literal["rotor", "joint"]


def _finite(name: str, value: float) -> float:
    try:
        x = float(value)
    except (TypeError, ValueError):
        raise ScenarioError(f"{name} must be a number, got {value!r}") from None
    if not math.isfinite(x):
        raise ScenarioError(f"{name} must be finite, got {value!r}")
    return x


def _positive(name: str, value: float) -> float:
    x = _finite(name, value)
    if x <= 0.0:
        raise ScenarioError(f"{name} must be > 0, got {x:g}")
    return x


def _non_negative(name: str, value: float) -> float:
    x = _finite(name, value)
    if x < 0.0:
        raise ScenarioError(f"{name} must be >= 0, got {x:g}")
    return x


def _pair(name: str, value: Any) -> tuple[float, float]:
    try:
        y, z = value
    except (TypeError, ValueError):
        raise ScenarioError(f"{name} must be a pair (y, z) in metres, got {value!r}") from None
    return (_finite(f"{name}[0]", y), _finite(f"{name}[1]", z))


@dataclasses.dataclass(frozen=True)
class Scenario:
    """One simulation of the bracing arm.

    Defaults reproduce the paper's Sec. 4.1 braced case: centre (0.9, 0.5) m, hand starting
    at the centre, elbow braced at y = 0.4 m, f_nd = 30 N, 30 s.

    Attributes:
        braced: Elbow on the table under Eq. 25 (True) or the same arm without a table,
            v = K_v l (False).
        load_kg: Point mass M at the hand [kg], >= 0.
        center_m: Trajectory centre (y_c, z_c) of Eqs. 26-27 [m].
        radius_m: Trajectory radius [m] (paper: 0.2).
        period_s: Trajectory period [s] (paper: 10).
        brace_y_m: Desired elbow position y_d2, also the initial y_2(0) [m].
        hand0_m: Initial hand position (y, z) [m]; None means the trajectory centre.
        force_N: Desired elbow normal force f_n2d [N].
        kp_hand_N_per_m: Hand position gain K_p4 (both axes) [N/m].
        kd_hand_Ns_per_m: Hand velocity gain K_d4 (both axes) [N s/m].
        kp_elbow_N_per_m: Elbow y position gain K_p2y [N/m].
        kd_elbow_Ns_per_m: Elbow y velocity gain K_d2y [N s/m].
        duration_s: Simulated time T [s].
        timestep_s: Physics time step h [s]; the controller runs every step.
        table_friction: Coulomb coefficient mu of the elbow pad on the table [-] (MuJoCo's
            contact; 0 makes a frictionless, condim-1 contact).
        controller_friction: The controller's sliding-friction coefficient K of Eq. 13 [-]
            (0 <= K < 1). Used only while the elbow slides; 0 is the frictionless form.
        reducer_friction_side: Where the reducer's viscous friction d_m acts: "rotor" (reflects
            as k^2 d_m at the joint) or "joint" (d_m at the joint). See README.
    """

    braced: bool = True
    load_kg: float = 0.0
    center_m: tuple[float, float] = (0.9, 0.5)
    radius_m: float = 0.2
    period_s: float = 10.0
    brace_y_m: float = 0.4
    hand0_m: tuple[float, float] | None = None
    force_N: float = 30.0
    kp_hand_N_per_m: float = 300.0
    kd_hand_Ns_per_m: float = 100.0
    kp_elbow_N_per_m: float = 150.0
    kd_elbow_Ns_per_m: float = 75.0
    duration_s: float = 30.0
    timestep_s: float = 0.001
    table_friction: float = 0.5
    controller_friction: float = 0.0
    reducer_friction_side: ReducerSide = "rotor"

    def __post_init__(self) -> None:
        set_ = object.__setattr__
        if not isinstance(self.braced, bool):
            raise ScenarioError(f"braced must be True or False, got {self.braced!r}")
        set_(self, "load_kg", _non_negative("load_kg", self.load_kg))
        set_(self, "center_m", _pair("center_m", self.center_m))
        set_(self, "radius_m", _non_negative("radius_m", self.radius_m))
        set_(self, "period_s", _positive("period_s", self.period_s))
        set_(self, "brace_y_m", _finite("brace_y_m", self.brace_y_m))
        if self.hand0_m is not None:
            set_(self, "hand0_m", _pair("hand0_m", self.hand0_m))
        set_(self, "force_N", _non_negative("force_N", self.force_N))
        for name in ("kp_hand_N_per_m", "kd_hand_Ns_per_m", "kp_elbow_N_per_m", "kd_elbow_Ns_per_m"):
            set_(self, name, _non_negative(name, getattr(self, name)))
        set_(self, "duration_s", _positive("duration_s", self.duration_s))
        set_(self, "timestep_s", _positive("timestep_s", self.timestep_s))
        if self.timestep_s > self.duration_s:
            raise ScenarioError(
                f"timestep_s must be <= duration_s ({self.duration_s:g} s), got {self.timestep_s:g}"
            )
        set_(self, "table_friction", _non_negative("table_friction", self.table_friction))
        k = _non_negative("controller_friction", self.controller_friction)
        if k >= 1.0:
            raise ScenarioError(f"controller_friction K must be in [0, 1) (Eq. 13), got {k:g}")
        set_(self, "controller_friction", k)
        if self.reducer_friction_side not in ("rotor", "joint"):
            raise ScenarioError(
                f"reducer_friction_side must be one of 'rotor', 'joint'; got {self.reducer_friction_side!r}"
            )
        if self.brace_y_m <= 0.0:
            raise ScenarioError(f"brace_y_m must be > 0 (the elbow braces ahead of joint 1), got {self.brace_y_m:g}")
        self.initial_q()  # raises ScenarioError when the elbow or the hand is unreachable

    @property
    def initial_hand_m(self) -> tuple[float, float]:
        """Initial hand position (y, z) [m]: ``hand0_m`` or the trajectory centre."""
        return self.center_m if self.hand0_m is None else self.hand0_m

    @property
    def steps(self) -> int:
        """Number of physics steps, round(T / h)."""
        return max(1, round(self.duration_s / self.timestep_s))

    def initial_q(self) -> tuple[float, float, float, float]:
        """Joint angles q(0) [rad]: elbow at (y_d2, 0), hand at the initial hand position."""
        return initial_posture(
            elbow=(self.brace_y_m, 0.0), hand=self.initial_hand_m, lengths=LINK_LENGTHS_M
        )

    def trajectory_reachable(self) -> bool:
        """Whether every point of the target circle is within reach of links 3-4 from the brace."""
        dy = self.center_m[0] - self.brace_y_m
        dz = self.center_m[1]
        reach = LINK_LENGTHS_M[2] + LINK_LENGTHS_M[3]
        return math.hypot(dy, dz) + self.radius_m <= reach

    def to_dict(self) -> dict[str, Any]:
        """Every input, JSON-ready; ``Scenario(**scenario.to_dict())`` rebuilds it."""
        out = dataclasses.asdict(self)
        out["center_m"] = list(self.center_m)
        out["hand0_m"] = None if self.hand0_m is None else list(self.hand0_m)
        return out

    @classmethod
    def from_dict(cls, values: dict[str, Any]) -> Scenario:
        """Build a scenario from :meth:`to_dict` output, naming any unknown key."""
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(values) - known)
        if unknown:
            raise ScenarioError(f"unknown scenario keys {unknown}; valid keys: {sorted(known)}")
        return cls(**values)

    def replace(self, **changes: Any) -> Scenario:
        """A copy with some fields changed (validated again)."""
        unknown = sorted(set(changes) - {f.name for f in dataclasses.fields(self)})
        if unknown:
            raise ScenarioError(
                f"unknown scenario fields {unknown}; valid: {sorted(f.name for f in dataclasses.fields(self))}"
            )
        return dataclasses.replace(self, **changes)
