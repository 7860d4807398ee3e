"""Sweep grids: the values of each axis (parsed from the command line), and the cases they make.

A grid varies four things of one base case: the hand load M, the trajectory centre's y_c (at
one z_c), the first brace's target y (placed on its surface with
:func:`bracemj.core.surfaces.lift`, as ``--brace`` does) and, optionally, the desired normal force
f_nd of every brace. Each run starts with the hand at its centre. For the paper's case the
default is the paper's Fig. 9 grid (357 runs); for any other case, the case's own values.
"""

from __future__ import annotations

import dataclasses
import functools
import math
from collections.abc import Mapping
from typing import TYPE_CHECKING, Any

from bracemj.core.case import Case, paper_case
from bracemj.core.surfaces import lift
from bracemj.errors import CaseError
from bracemj.studies.sweep.paper import (
    GRID_DECIMALS,
    PAPER_BRACES_M,
    PAPER_CENTER_Z_M,
    PAPER_CENTERS_Y_M,
    PAPER_LOADS_KG,
)

if TYPE_CHECKING:
    from bracemj.core.model import Arm

#: Fraction of a step by which a range's stop may fall short of start + k * step through
#: rounding and still count as reached (0.2:1.0:0.05 has 17 values, not 16).
_STEP_SLACK = 1e-6

#: Round-off allowed on a unit normal's component along a world axis [-] (the plane test of
#: :func:`bracemj.core.model.site_plane_normal` has the same bound).
_UNIT_TOL = 1e-9

#: Largest number of runs of a grid unless the caller allows more (``--max-runs``): a typing
#: slip such as a step of 1e-9 makes millions of runs, refused at once instead of hanging.
MAX_RUNS = 10_000

#: Statuses of a sweep run; only "ok" runs enter the optima. "contact-lost" means a brace left
#: its surface inside the E* window (t >= 3 s), where the energy is no longer a braced energy.
#: A lift-off only during the start-up transient (before 3 s, while the motor currents build
#: up) keeps "ok": E*_sum excludes that time, as the paper's Eq. 32 does; ``run_status`` and
#: ``contact_lost_s`` still record it. "unreachable": part of the hand's circle is beyond the
#: reach of the links after the last brace (``trajectory_reachable`` false), so the hand does not
#: follow it there and the energy is not the task's. "not-tracking": the hand error after 3 s
#: exceeded the case's ``hand_error_limit_m``.
STATUSES = ("ok", "contact-lost", "unreachable", "not-tracking", "diverged")


def sweep_status(summary: Mapping[str, Any]) -> str:
    """The sweep status (see :data:`STATUSES`) of a run summary (``RunSummary.to_dict()``): the
    run's own ``status``, whose rule is the one of every command (:class:`bracemj.engine.summary.RunSummary`)."""
    return summary["status"]


def parse_values(text: str, *, name: str, max_values: int = MAX_RUNS) -> tuple[float, ...]:
    """Parse ``"a,b,c"`` or an inclusive ``"start:stop:step"`` into floats.

    Args:
        text: The option's value.
        name: The option, for messages.
        max_values: Most values accepted (checked before a range is expanded).

    Raises:
        CaseError: Empty, not numeric, a reversed range, a step <= 0, a repeated value or more
            than ``max_values`` values; the message names the option and the accepted forms.
    """
    forms = "a comma-separated list (0,0.2,1.2) or an inclusive range start:stop:step (0.2:1.0:0.05)"
    text = text.strip()
    if not text:
        raise CaseError(f"{name} is empty; give {forms}")
    try:
        if ":" in text:
            parts = [float(p) for p in text.split(":")]
            if len(parts) != 3 or not all(math.isfinite(p) for p in parts):
                raise ValueError
            start, stop, step = parts
            if step <= 0.0:
                raise CaseError(f"{name}: the step of {text!r} must be > 0")
            if stop < start:
                raise CaseError(f"{name}: the range {text!r} is reversed (stop < start); give start <= stop")
            count = math.floor((stop - start) / step + _STEP_SLACK) + 1
            _check_count(count, name=name, max_values=max_values)
            return tuple(round(start + k * step, GRID_DECIMALS) for k in range(count))
        values = tuple(float(p) for p in text.split(","))
        if not all(math.isfinite(v) for v in values):
            raise ValueError
    except CaseError:
        raise  # a specific message (it is also a ValueError)
    except ValueError:
        raise CaseError(f"{name}: cannot read {text!r}; give {forms}") from None
    if len(set(values)) != len(values):
        raise CaseError(f"{name}: {text!r} repeats a value")
    _check_count(len(values), name=name, max_values=max_values)
    return values


def _check_count(count: int, *, name: str, max_values: int) -> None:
    if count > max_values:
        raise CaseError(f"{name} gives {count} runs, more than the limit of {max_values}; "
                        "use a coarser step or raise the limit (--max-runs)")


def _paper_form(case: Case) -> dict[str, Any]:
    """``case.to_dict()`` without its name and the fields a grid sets (load, centre, first
    brace target, forces, initial hand position)."""
    d = case.to_dict()
    for key in ("name", "load_kg", "hand0_m"):
        d.pop(key, None)
    d["trajectory"].pop("center_m")
    for i, brace in enumerate(d["brace"]):
        brace.pop("force_N")
        if i == 0:
            brace.pop("target_m")
    return d


def matches_paper(case: Case) -> bool:
    """Whether ``case`` is the paper's Sec. 4.1 case (30 s, its gains, motors, arm, ...) in
    everything a grid does not set."""
    return _paper_form(case) == _paper_form(paper_case())


@dataclasses.dataclass(frozen=True)
class Grid:
    """A sweep grid: every combination of force, load, centre and bracing position.

    Attributes:
        base: The case every run starts from (gains, duration, friction, time step, ...).
        loads_kg: Hand loads M [kg], each >= 0.
        centers_y_m: Trajectory centres y_c [m] (x_c stays the case's).
        center_z_m: The centres' z_c [m].
        braces_y_m: Target y of the first brace [m] (on its surface; paper: y_d2 = y_2(0)).
        forces_N: Desired normal force f_nd of every brace [N]; None keeps the case's forces.
        max_runs: Most runs allowed.
    """

    base: Case = dataclasses.field(default_factory=paper_case)
    loads_kg: tuple[float, ...] = PAPER_LOADS_KG
    centers_y_m: tuple[float, ...] = PAPER_CENTERS_Y_M
    center_z_m: float = PAPER_CENTER_Z_M
    braces_y_m: tuple[float, ...] = PAPER_BRACES_M
    forces_N: tuple[float, ...] | None = None
    max_runs: int = MAX_RUNS

    @classmethod
    def for_case(cls, case: Case) -> Grid:
        """The default grid of a case: the paper's Fig. 9 grid if :func:`matches_paper`, else
        the case's own load, centre, brace target and forces (one run)."""
        if matches_paper(case):
            return cls(base=case)
        center = case.trajectory.center_m
        brace_y = (case.braces[0].target_m[1],) if case.braces else ()
        return cls(base=case, loads_kg=(case.load_kg,), centers_y_m=(center[1],), center_z_m=center[2],
                   braces_y_m=brace_y)

    @property
    def size(self) -> int:
        """Number of runs."""
        forces = 1 if self.forces_N is None else len(self.forces_N)
        return forces * len(self.loads_kg) * len(self.centers_y_m) * len(self.braces_y_m)

    def case_at(self, *, force_N: float | None, load_kg: float, center_y_m: float, brace_y_m: float) -> Case:
        """The run at one grid point (``force_N`` None: the base case's forces).

        Raises:
            CaseError: A value out of range or a brace y whose vertical misses the surface.
        """
        base = self.base
        b0 = base.braces[0]
        target = lift(b0.surface, (b0.target_m[0], brace_y_m, b0.target_m[2]))
        trajectory = dataclasses.replace(base.trajectory,
                                         center_m=(base.trajectory.center_m[0], center_y_m, self.center_z_m))
        braces = [dataclasses.replace(b0, target_m=tuple(target.tolist())), *base.braces[1:]]
        if force_N is not None:
            braces = [dataclasses.replace(b, force_N=force_N) for b in braces]
        # One new case, validated once (a replace per field would validate it each time).
        return base.replace(load_kg=load_kg, hand0_m=None, trajectory=trajectory, braces=tuple(braces))

    def cases(self) -> list[Case]:
        """The runs: force-major, then load, centre and bracing position (the CSV's row order).

        Built once per grid (the command checks them before it runs them).

        Raises:
            CaseError: A case with no braces, an empty axis, more than :attr:`max_runs` runs, a
                negative load or a run that cannot be built (the message names the run).
        """
        return list(self._cases)

    @functools.cached_property
    def _cases(self) -> tuple[Case, ...]:
        if not self.base.active_braces:
            raise CaseError(f"the sweep moves the first brace's target; case {self.base.name!r} has no "
                            "active brace (give a braced case)")
        for name in ("loads_kg", "centers_y_m", "braces_y_m", "forces_N"):
            if getattr(self, name) == ():
                raise CaseError(f"the sweep grid has no {name}; give at least one value")
        if self.size > self.max_runs:
            raise CaseError(f"the sweep grid has {self.size} runs, more than the limit of {self.max_runs}; "
                            "use fewer values or raise the limit (--max-runs)")
        negative = [m for m in self.loads_kg if m < 0.0]
        if negative:
            raise CaseError(f"hand loads must be >= 0 kg, got {negative}")
        out = []
        for force in (None,) if self.forces_N is None else self.forces_N:
            for load in self.loads_kg:
                for yc in self.centers_y_m:
                    for yb in self.braces_y_m:
                        try:
                            out.append(self.case_at(force_N=force, load_kg=load, center_y_m=yc, brace_y_m=yb))
                        except CaseError as exc:
                            where = (f"load {load:g} kg, centre y {yc:g} m, z {self.center_z_m:g} m, brace y {yb:g} m"
                                     + ("" if force is None else f", force {force:g} N"))
                            raise CaseError(f"run ({where}): {exc}") from None
        return tuple(out)


def in_paper_plane(arm: Arm) -> bool:
    """Whether the arm's hand moves in the world's y-z plane, as the paper's arm does (Fig. 1).

    Such a case's points are given as (y, z), its first brace by its y, and S = y_c - brace y
    is the paper's S; any other case's points are given in all three world coordinates.
    """
    import mujoco

    from bracemj.core.model import site_plane_normal

    data = mujoco.MjData(arm.model)
    mujoco.mj_kinematics(arm.model, data)
    w = site_plane_normal(arm.model, data, arm.hand_site)
    return w is not None and abs(abs(float(w[0])) - 1.0) <= _UNIT_TOL


def _point(p: tuple[float, ...]) -> str:
    return "(" + ", ".join(f"{x:g}" for x in p) + ") m"


def describe(case: Case, *, paper_plane: bool) -> str:
    """A grid point in words: load, centre, first brace target and its force, in the paper's
    (y, z) if ``paper_plane`` (:func:`in_paper_plane`), else in (x, y, z)."""
    c = case.trajectory.center_m
    centre = _point(c[1:]) if paper_plane else _point(c)
    if not case.braces:
        return f"case {case.name!r}, load {case.load_kg:g} kg, centre {centre}"
    b0 = case.braces[0]
    at = f"y {b0.target_m[1]:g} m" if paper_plane else _point(b0.target_m)
    return f"load {case.load_kg:g} kg, centre {centre}, {b0.site} at {at}, f_nd {b0.force_N:g} N"
