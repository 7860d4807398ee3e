"""What a case compiles of the law (:mod:`bracemj.law.compiled`): only the code it uses.

In a fresh interpreter with an empty numba cache (``NUMBA_CACHE_DIR`` a new folder, so every
function the law calls compiles and shows up in its dispatcher's signatures), the paper's case
(one plane, the normal law, no curved or posture task, no dry friction) is bound
(:class:`~bracemj.engine.loop.ClosedLoop`), then the panda's (the contact law, dry friction,
a posture task). The counts of compiled signatures per function after each are the figures:
none for the parts the paper's case does not use, and one ``force_law`` for both force laws.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest

pytestmark = pytest.mark.slow   # two cold compiles of the law (an empty numba cache)

#: Binds each case named on the command line in turn and prints, after each, every compiled
#: function of the law's modules with its number of signatures.
_SCRIPT = """
import json, sys
import numba
from bracemj.core.case import load_case
from bracemj.core.model import build_model
from bracemj.engine import block, kernels_step
from bracemj.engine.loop import ClosedLoop
from bracemj.law import compiled, contact, kernels

counts = []
for name in sys.argv[1:]:
    case = load_case(name)
    ClosedLoop(build_model(case), case)
    counts.append({f"{m.__name__}.{k}": len(d.signatures) for m in (kernels, compiled, contact, kernels_step, block)
                   for k, d in vars(m).items() if isinstance(d, numba.core.registry.CPUDispatcher)})
print(json.dumps(counts))
"""

#: The functions of the curved tasks, the posture task, the dry friction and the contact law.
_NOT_IN_PAPER = ("bracemj.law.kernels.curved_task_terms", "bracemj.law.kernels.surface_tangents",
                 "bracemj.law.kernels.posture_torque", "bracemj.law.kernels.null_space_torque",
                 "bracemj.law.kernels.dry_friction", "bracemj.law.kernels.tangent_rows",
                 "bracemj.law.kernels.contact_targets", "bracemj.law.kernels.normal_schur",
                 "bracemj.law.compiled._contact_torque", "bracemj.law.contact.current_loop_voltage")
#: Of those, what the panda's case uses: every one but the curved tasks'.
_IN_PANDA = _NOT_IN_PAPER[2:]


@pytest.fixture(scope="module")
def counts(tmp_path_factory) -> list[dict[str, int]]:
    """Signatures per compiled function after binding the paper's case, then the panda's."""
    env = {**os.environ, "NUMBA_CACHE_DIR": str(tmp_path_factory.mktemp("numba_cache")), "MUJOCO_GL": "disable"}
    proc = subprocess.run([sys.executable, "-c", _SCRIPT, "paper", "panda"], capture_output=True, text=True,
                          env=env, check=True)
    return json.loads(proc.stdout)


def test_paper_case_compiles_one_step_and_none_of_the_parts_it_does_not_use(counts):
    paper = counts[0]
    assert paper["bracemj.engine.block.run_block"] == 1   # the law's one entry point
    assert paper["bracemj.engine.kernels_step.control_step"] == 0   # inlined into it, not compiled apart
    assert paper["bracemj.law.kernels.force_law"] == 1
    assert paper["bracemj.law.kernels.task_terms"] == 1
    assert {name: paper[name] for name in _NOT_IN_PAPER} == dict.fromkeys(_NOT_IN_PAPER, 0)


def test_contact_law_and_dry_friction_compile_when_a_case_uses_them_with_the_same_force_law(counts):
    panda = counts[1]
    assert panda["bracemj.engine.block.run_block"] == 2   # the paper's and the panda's
    assert {name: panda[name] for name in _IN_PANDA} == dict.fromkeys(_IN_PANDA, 1)
    assert panda["bracemj.law.kernels.curved_task_terms"] == 0
    assert panda["bracemj.law.kernels.force_law"] == 1   # both force laws call it with the same types
