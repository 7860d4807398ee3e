"""MuJoCo's C functions called from compiled (numba) code: the version-sensitive part of
:mod:`bracemj.engine.block`, beside :mod:`bracemj.core.compat` (which documents it).

libmujoco, the library the ``mujoco`` package ships, is loaded into LLVM's symbol table when
this module is imported, and :data:`mj_step1`, :data:`mj_step2`, :data:`mj_get_state` and
:data:`mj_mul_jac_t_vec` are numba's declarations of four of its functions (their C signatures
of MuJoCo 4.0). A compiled function that calls them finds the symbols when numba loads it, from
its cache too, so nothing of this process (no address) is baked into the cached code. The model
and the data go in as their addresses (:func:`address`, an ``int``) and become pointers inside
(:func:`pointer`). What the bindings give as scalars, a step's constraint counts and the
``efc_force`` pointer, compiled code reads from the struct (:func:`load_int`,
:func:`load_word`, :func:`load_double`) at offsets laid out from MuJoCo's own declaration of
``mjData`` and checked against the bindings (:func:`constraint_fields`; None, and the Python
path, where they disagree).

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

import ctypes
import functools
import glob
import math
import os
from typing import NamedTuple

import llvmlite.binding as llvm
import mujoco
import numba
from llvmlite import ir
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
#: ``void mj_mulJacTVec(const mjModel* m, const mjData* d, mjtNum* res, const mjtNum* vec)``.
mj_mul_jac_t_vec = numba.types.ExternalFunction(
    "mj_mulJacTVec", numba.types.void(numba.types.voidptr, numba.types.voidptr, numba.types.voidptr,
                                      numba.types.voidptr))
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


#: Bytes of a C ``int`` (the step's constraint counts) and of an ``mjtNum`` (a constraint row's force).
INT_BYTES, NUM_BYTES = ctypes.sizeof(ctypes.c_int), ctypes.sizeof(ctypes.c_double)
#: Bytes of the C scalar types in ``mjData``'s header (x86-64 and arm64 alike).
_SCALAR_BYTES = {"int": 4, "mjtBool": 1, "mjtNum": 8, "mjtSize": 8, "size_t": 8, "uintptr_t": 8}


class ConstraintFields(NamedTuple):
    """Where a step's constraint counts and forces are in ``mjData`` [bytes from its start].

    Attributes:
        counts: ``ne``, ``nf``, ``nl``, ``nefc``: four consecutive ``int`` from here.
        efc_force: The ``mjtNum* efc_force`` pointer (the rows' forces, ``nefc`` of them).
    """

    counts: int
    efc_force: int


def _bytes(t) -> tuple[int, int]:
    """(size, alignment) [bytes] of an introspected C type of ``mjData``'s header."""
    from mujoco.introspect import ast_nodes

    if isinstance(t, ast_nodes.PointerType):
        return 8, 8
    if isinstance(t, ast_nodes.ArrayType):
        size, align = _bytes(t.inner_type)
        return size * math.prod(t.extents), align
    if t.name in _SCALAR_BYTES:
        return _SCALAR_BYTES[t.name], _SCALAR_BYTES[t.name]
    from mujoco.introspect import structs as declared

    end, align = _layout(declared.STRUCTS[t.name].fields, until=None)
    return -(-end // align) * align, align


def _layout(fields, *, until: str | None) -> tuple[int, int]:
    """C's layout of ``fields`` from 0: (offset of ``until``, or the end; the largest alignment)."""
    offset, largest = 0, 1
    for f in fields:
        size, align = _bytes(f.type)
        offset = -(-offset // align) * align
        if f.name == until:
            return offset, largest
        offset, largest = offset + size, max(largest, align)
    return offset, largest


@functools.cache
def _offsets() -> dict[str, int] | None:
    """The fields :func:`constraint_fields` reads, by offset from ``mjData.warning`` [bytes], and
    ``number``'s in ``mjWarningStat``; None where the declaration cannot be laid out here."""
    try:
        from mujoco.introspect import structs as declared

        fields = declared.STRUCTS["mjData"].fields
        start = [f.name for f in fields].index("warning")
        rel = {name: _layout(fields[start:], until=name)[0] for name in ("ne", "time", "qpos", "qvel", "act",
                                                                         "efc_force")}
        rel["number"] = _layout(declared.STRUCTS["mjWarningStat"].fields, until="number")[0]
    except (ImportError, KeyError, AttributeError, ValueError):
        return None
    return rel


def constraint_fields(data: mujoco.MjData) -> ConstraintFields | None:
    """:class:`ConstraintFields` of this MuJoCo's ``mjData``, laid out from its introspected
    declaration (``mujoco.introspect``) after the ``warning`` array (whose address the bindings
    give), and checked against the bindings on ``data``: ``ne``, ``nf``, ``nl``, ``nefc``,
    ``time`` and the ``qpos``, ``qvel``, ``act`` and ``efc_force`` pointers. None where the
    declaration has a type this layout does not know or any check fails (the caller then reads
    them through the bindings)."""
    rel = _offsets()
    if rel is None:
        return None
    base = data.warning.number.ctypes.data - rel["number"]   # &data->warning[0]
    at = {name: base + off for name, off in rel.items()}
    ints = [ctypes.c_int.from_address(at["ne"] + INT_BYTES * i).value for i in range(4)]
    pointers = {name: ctypes.c_void_p.from_address(at[name]).value or 0 for name in ("qpos", "qvel", "act",
                                                                                   "efc_force")}
    views = {name: getattr(data, name) for name in ("qpos", "qvel", "act", "efc_force")}
    ok = (ints == [data.ne, data.nf, data.nl, data.nefc] and ctypes.c_double.from_address(at["time"]).value == data.time
          and all(pointers[n] == v.ctypes.data for n, v in views.items() if v.size))   # (an empty view points anywhere)
    origin = address(data)
    return ConstraintFields(at["ne"] - origin, at["efc_force"] - origin) if ok else None


@intrinsic
def load_int(typingctx, addr):  # pragma: no cover - compiled
    """The C ``int`` at an address (in compiled code only)."""
    def codegen(context, builder, signature, args):
        return builder.sext(builder.load(builder.inttoptr(args[0], ir.IntType(32).as_pointer())), ir.IntType(64))
    return numba.types.int64(addr), codegen


@intrinsic
def load_word(typingctx, addr):  # pragma: no cover - compiled
    """The 8-byte word (a pointer's value) at an address, as an integer (in compiled code only)."""
    def codegen(context, builder, signature, args):
        return builder.load(builder.inttoptr(args[0], ir.IntType(64).as_pointer()))
    return numba.types.int64(addr), codegen


@intrinsic
def load_double(typingctx, addr):  # pragma: no cover - compiled
    """The ``double`` at an address (in compiled code only)."""
    def codegen(context, builder, signature, args):
        return builder.load(builder.inttoptr(args[0], ir.DoubleType().as_pointer()))
    return numba.types.float64(addr), codegen
