"""bracemj: a MuJoCo simulation of the bracing manipulator of Kondo, Minami, Li and Yanou.

Typical use::

    from bracemj import Scenario, simulate
    result = simulate(Scenario(braced=True))
    result.summary["energy_J"], result.series["hand_m"]
"""

__version__ = "0.1.0"

from bracemj.errors import (
    BracemjError,
    ContactLostWarning,
    ModelError,
    ScenarioError,
    SimulationDiverged,
)
from bracemj.scenario import Scenario
from bracemj.simulate import Result, simulate

__all__ = [
    "BracemjError",
    "ContactLostWarning",
    "ModelError",
    "Result",
    "Scenario",
    "ScenarioError",
    "SimulationDiverged",
    "__version__",
    "simulate",
]
