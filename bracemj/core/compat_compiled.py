"""MuJoCo's C functions called from compiled (numba) code: the version-sensitive part of
:mod:`bracemj.engine.block`, beside :mod:`bracemj.core.compat` (which documents it).

libmujoco, the library the ``mujoco`` package ships, is loaded into LLVM's symbol table when
this module is imported, and :data:`mj_step1`, :data:`mj_step2` and :data:`mj_get_state` are
numba's declarations of three of its functions (their C signatures of MuJoCo 4.0). A compiled
function that calls them finds the symbols when numba loads it, from its cache too, so nothing
of this process (no address) is baked into the cached code. The model and the data go in as
their addresses (:func:`address`, an ``int``) and become pointers inside (:func:`pointer`).

**MuJoCo's errors.** The Python bindings turn ``mju_error`` into ``mujoco.FatalError``; a call
from compiled code cannot: MuJoCo's default handler prints ``ERROR: ...`` and ends the process
with exit code 1. With MuJoCo 4.0.1 that is what a stack overflow in ``mj_stackAlloc`` does
(a ``<size memory>`` too small for the narrowphase's buffers); an arena too small for the
contacts or the constraint rows is a warning (``mjWARN_CONTACTFULL``, ``mjWARN_CNSTRFULL``),
which the compiled block checks like every warning. Warnings reach the Python handler of
:func:`bracemj.core.compat.captured_warnings` from compiled code too, which runs without the
GIL (numba's ``nogil``): the bindings' callback is called all the same (tests/test_block.py).
"""

from __future__ import annotations

import glob
import os

import llvmlite.binding as llvm
import mujoco
import numba
from numba.core import cgutils
from numba.extending import intrinsic

from bracemj.errors import ModelError


def _library_path() -> str:
    """The shared library the ``mujoco`` package ships (``libmujoco.so.<version>`` on Linux)."""
    folder = os.path.dirname(mujoco.__file__)
    found = sorted(glob.glob(os.path.join(folder, "libmujoco.so*")) + glob.glob(os.path.join(folder, "*mujoco*.dylib"))
                   + glob.glob(os.path.join(folder, "mujoco*.dll")))
    if not found:
        raise ModelError(f"no MuJoCo shared library next to {mujoco.__file__} (the compiled block needs it)")
    return found[0]


llvm.load_library_permanently(_library_path())

_void_md = numba.types.void(numba.types.voidptr, numba.types.voidptr)
#: ``void mj_step1(const mjModel* m, mjData* d)``.
mj_step1 = numba.types.ExternalFunction("mj_step1", _void_md)
#: ``void mj_step2(const mjModel* m, mjData* d)``.
mj_step2 = numba.types.ExternalFunction("mj_step2", _void_md)
#: ``void mj_getState(const mjModel* m, const mjData* d, mjtNum* state, int sig)``.
mj_get_state = numba.types.ExternalFunction(
    "mj_getState", numba.types.void(numba.types.voidptr, numba.types.voidptr, numba.types.voidptr, numba.types.int32))
#: ``mjSTATE_TIME``: the state component :data:`mj_get_state` reads for the time [s].
STATE_TIME = int(mujoco.mjtState.mjSTATE_TIME)


@intrinsic
def pointer(typingctx, addr):  # pragma: no cover - compiled
    """An address (an integer) as a ``void*`` (in compiled code only)."""
    def codegen(context, builder, signature, args):
        return builder.inttoptr(args[0], cgutils.voidptr_t)
    return numba.types.voidptr(addr), codegen


def address(obj: mujoco.MjModel | mujoco.MjData) -> int:
    """The address of the C struct behind an ``MjModel`` or ``MjData`` (valid for the object's life)."""
    return int(obj._address)
