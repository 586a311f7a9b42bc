"""The compiled batch step: the one-vehicle `step` of taipan_sitl.dynamics.equations, compiled by numba and
called for every row of a batch with that row's parameters (taipan_sitl.batch.batch_params), and its on-disk
cache, keyed on everything the machine code depends on (docs/model.md §7). Importing this module imports
numba.

Why a key of our own: numba's index key is the kernel's signature, the CPU (name and features), the
bytecode of the kernel alone and the pickled values of its closure variables, and its freshness stamp is
the content of the one file that defines the kernel. The functions the kernel calls (registered with
register_jitable, in forces.py, hull.py, equations.py, batch_step.py) are compiled into the same
machine code but are in neither, so an edit to any of them left numba loading the machine code of the old
source. Here the cache folder and the stamp are a hash of the source files of every function compiled
into the kernel and of the code objects this process compiles (so a file edited after its import cannot
pair new text with old code), of every constant global they read, and of the Python, numba, llvmlite and
numpy versions; numba's own key still adds the signature and the CPU. Nothing else reaches the machine
code: the vehicle's numbers are arguments, not compile-time constants.
"""
from __future__ import annotations

import contextlib
import fcntl
import functools
import hashlib
import inspect
import marshal
import os
import sys
import types
from pathlib import Path
from typing import Any, cast

import numpy as np

try:
    import llvmlite
    import llvmlite.binding
    import llvmlite.ir
    import numba
    import numba.extending
    from numba.core.caching import CompileResultCacheImpl, FunctionCache, _CacheLocator
except ImportError as error:
    raise ImportError("stepping a batch of vehicles (state (N, 16)) needs numba: "
                      "pip install 'numba>=0.60'") from error

from taipan_sitl.batch.batch_step import _as_tuple, rk4_slope, stage
from taipan_sitl.dynamics.equations import (BOUNDS, FLAT_BOUNDS, N_PARAMS, SURFACE, clipped_targets, finish_step, rates,
                                            step)
from taipan_sitl.dynamics.forces import clip, forces, rotation
from taipan_sitl.dynamics.hull import accelerations, blend9, emerged, solve3, surface_forces

# numba.config makes its names at import from the environment (globals().update), which mypy cannot see.
_NUMBA_CONFIG: Any = numba.config


def _views(row, bounds):
    """A parameter row cut into views nested like TaipanModel.constants (nested tuples of floats in Python,
    the same nesting of array views here: a view passes a pointer where a tuple would pass every number
    on the stack at each call that stays out of line, the surface's). bounds: the blocks'
    (start, stop) in a row, flattened (equations.FLAT_BOUNDS)."""
    r0, r1, f0, f1, h0, h1, d0, d1, w0, w1, g0, g1 = bounds
    return row[r0:r1], row[f0:f1], (row[h0:h1], row[d0:d1], row[w0:w1], row[g0:g1])


# Runs side by side (docs/model.md §7, "Runs in SIMD lanes"): the submerged step of a block of BLOCK runs,
# one run a column, is a loop LLVM vectorises, four runs to an AVX2 instruction. Its checks that the
# block's arrays do not overlap exceed LLVM's default limits (8 pairs; the parameters are 296 rows), so
# they are raised, for this process (the values are in this file, which the cache key hashes).
BLOCK = 64
LLVM_OPTIONS = ("-runtime-memory-check-threshold=100000", "-vectorize-memory-check-threshold=100000")
for _option in LLVM_OPTIONS:
    llvmlite.binding.set_option("taipan", _option)


def _put(block, b, s):
    """The 16 states into column b of a block (written out: a tuple indexed by a variable is a switch)."""
    block[0, b], block[1, b], block[2, b], block[3, b], block[4, b], block[5, b], block[6, b], block[7, b], \
        block[8, b], block[9, b], block[10, b], block[11, b], block[12, b], block[13, b], block[14, b], \
        block[15, b] = s


def _column_typing(typingctx, array, b, start, length):
    """The tuple (array[start, b], ..., array[start + length - 1, b]) of a 2-D float array, start and
    length constants: straight loads, where unpacking a view checks its length (an exit that stops LLVM
    vectorising the loop) and numba's to_fixed_tuple copies the tuple at each element."""
    if not isinstance(start, numba.types.IntegerLiteral) or not isinstance(length, numba.types.IntegerLiteral):
        raise numba.core.errors.RequireLiteralValue("start and length must be constants")
    first, n = start.literal_value, length.literal_value
    result = numba.types.UniTuple(numba.types.float64, n)

    def codegen(context, builder, signature, args):
        values = context.make_array(signature.args[0])(context, builder, args[0])
        row_stride = builder.extract_value(values.strides, 0)
        pointer = builder.gep(values.data, [args[1]])            # column b of row 0
        out = context.get_constant_undef(result)
        for j in range(n):
            offset = builder.mul(row_stride, context.get_constant(numba.types.intp, first + j))
            element = builder.bitcast(builder.gep(builder.bitcast(pointer, _BYTE_POINTER), [offset]),
                                      pointer.type)
            out = builder.insert_value(out, builder.load(element), j)
        return out
    return result(array, b, start, length), codegen


# Any: mypy would check calls against the typing function's signature (typingctx first).
_column: Any = numba.extending.intrinsic(_column_typing)
_BYTE_POINTER = llvmlite.ir.IntType(8).as_pointer()


def _column_constants(params, b):
    """Column b of a block's parameters as equation_constants' nested tuples. _column takes its bounds as
    literals (numba does not see a global tuple's items as constants): COLUMNS, checked below."""
    return (_column(params, b, 0, 31), _column(params, b, 31, 55),
            (_column(params, b, 86, 45), _column(params, b, 131, 55), _column(params, b, 186, 55),
             _column(params, b, 241, 55)))


COLUMNS = ((0, 31), (31, 55), (86, 45), (131, 55), (186, 55), (241, 55))     # _column_constants' literals
if COLUMNS != tuple((start, stop - start) for start, stop in BOUNDS):
    raise ImportError(f"batch_kernel._column_constants reads the blocks {COLUMNS}; equations.BOUNDS is {BOUNDS}")


def _step_block(states, commands, params, m, out, h, ideal_fins):
    """The submerged step of the first m runs of a block, one run a column: states (16, BLOCK), commands
    (3, BLOCK), params (N_PARAMS, BLOCK), into out (16, BLOCK). The loop LLVM vectorises."""
    for b in range(m):
        k = _column_constants(params, b)
        targets = clipped_targets(commands[0, b], commands[1, b], commands[2, b], k[0], ideal_fins)
        s = (states[0, b], states[1, b], states[2, b], states[3, b], states[4, b], states[5, b], states[6, b],
             states[7, b], states[8, b], states[9, b], states[10, b], states[11, b], states[12, b],
             states[13, b], states[14, b], states[15, b])
        _put(out, b, step(s, targets, h, k, ideal_fins, False))


def _step_rows(states, commands, row, index, table, h, ideal_fins, substeps, out):
    """The full steps (free surface included) of the runs whose surface flag is on, one after the other,
    into `out`; `row` is the buffer it rewrites."""
    k = _views(row, FLAT_BOUNDS)
    for i in range(states.shape[1]):
        for j in range(index.shape[0]):
            row[index[j]] = table[j, i]
        if row[SURFACE]:
            targets = clipped_targets(commands[0, i], commands[1, i], commands[2, i], k[0], ideal_fins)
            s = _as_tuple(states[:, i])
            for _ in range(substeps):
                s = step(s, targets, h, k, ideal_fins)
            for j in range(16):
                out[j, i] = s[j]


def _period_into(state, targets, row, h, substeps, ideal_fins, out):
    """The loop of _period_one, into `out`."""
    k = _views(row, FLAT_BOUNDS)
    s = _as_tuple(state)
    for _ in range(substeps):
        s = step(s, targets, h, k, ideal_fins)
    for j in range(16):
        out[j] = s[j]


def _rates_into(state, targets, row, ideal_fins, out):
    """The derivative of _rates_one, into `out`."""
    new = rates(_as_tuple(state), targets, _views(row, FLAT_BOUNDS), ideal_fins)
    for j in range(16):
        out[j] = new[j]


# Every Python function the kernels run. register_jitable leaves them as they are for the one-vehicle path
# and lets numba compile them where compiled code calls them; a function missing here fails to compile,
# so this list is complete, and the cache key below hashes their files and code.
COMPILED = (rotation, clip, _as_tuple, stage, rk4_slope, blend9, solve3, forces, emerged, surface_forces,
            accelerations, clipped_targets, rates, finish_step, step, _views, _put, _column_constants,
            _step_block, _step_rows, _period_into, _rates_into)
# How they are compiled (docs/model.md §7, "Inlined, without reference counts"). forceinline marks the
# LLVM function alwaysinline: LLVM's inliner, not numba's (whose inline="always" re-types the whole body
# at every call site and took minutes), so a step is one loop body reading its parameters from the row
# buffer (LLVM's own threshold left `rates` and `forces` out of line, each call unpacking its views).
# The free-surface path stays a call. _nrt=False: no reference counting in them; every view's incref
# and decref (an atomic add, ~60 a step, all on the row buffer's one counter) cost more than the
# physics. They only read and write the arrays a kernel allocated and holds, and return no array (a
# kernel would release a reference they never took), so none is needed. boundscheck: the index checks
# tell LLVM the block's bounds, without which it cannot check the arrays apart and does not vectorise
# (in the loop the checks fold away: the blocks' shapes are constants). error_model="numpy": a division
# by zero gives inf or nan (IEEE) instead of an exception, whose exit would stop the vectoriser; only a
# zero quaternion or a degenerate hull divides by zero.
OUT_OF_LINE = (surface_forces, accelerations)
for _function in COMPILED:
    numba.extending.register_jitable(forceinline=_function not in OUT_OF_LINE, _nrt=False, error_model="numpy",
                                     boundscheck=True)(_function)


def _step_all(states, commands, base, index, table, h, ideal_fins, substeps):
    """`substeps` RK4 steps of each run with its own parameters, its command held and clipped as the
    one-vehicle path clips it: states (16, N), commands (3, N), one run a column as in the blocks (a
    block's copy is a sweep per state). The parameters come split by what varies (PerRunParams): `base`
    the numbers all runs share, column i of `table` (n_varying, N) run i's values of those at `index`.
    Runs go BLOCK at a time through _step_block, the block's shared rows written once, its varying rows
    copied from `table`, then all its substeps (a control period) before it is copied out. Submerged: the
    runs whose free surface is on are stepped again by _step_surface (batch_step)."""
    n = states.shape[1]
    out = np.empty_like(states)
    params, st, ct, ot = np.empty((N_PARAMS, BLOCK)), np.empty((16, BLOCK)), np.empty((3, BLOCK)), \
        np.empty((16, BLOCK))
    for p in range(N_PARAMS):               # the shared parameters' rows, once
        params[p, :] = base[p]
    for c0 in range(0, n, BLOCK):
        m = min(BLOCK, n - c0)
        for j in range(index.shape[0]):
            p = index[j]
            for b in range(m):
                params[p, b] = table[j, c0 + b]
        for j in range(16):
            for b in range(m):
                st[j, b] = states[j, c0 + b]
        for j in range(3):
            for b in range(m):
                ct[j, b] = commands[j, c0 + b]
        for i in range(substeps):
            if i > 0:         # the last substep's result in, by loops: swapped buffers or a slice copy slowed it
                for j in range(16):
                    for b in range(m):
                        st[j, b] = ot[j, b]
            _step_block(st, ct, params, m, ot, h, ideal_fins)
        for j in range(16):
            for b in range(m):
                out[j, c0 + b] = ot[j, b]
    return out


def _step_surface(states, commands, base, index, table, h, ideal_fins, substeps, out):
    """The full steps (free surface included) of the runs whose surface flag is on, one after the other,
    into `out`, _step_all's result for the same arguments."""
    _step_rows(states, commands, base.copy(), index, table, h, ideal_fins, substeps, out)


def _period_one(state, ts, tr, trpm, row, h, substeps, ideal_fins):
    """`substeps` RK4 steps of one vehicle towards the actuator targets (ts, tr, trpm), held: the loop of
    Simulation.integrate, compiled (taipan_sitl.batch.compiled_step). The bounds are the module's constant."""
    out = np.empty(16)
    _period_into(state, (ts, tr, trpm), row, h, substeps, ideal_fins, out)
    return out


def _rates_one(state, ts, tr, trpm, row, ideal_fins):
    """One vehicle's derivative (equations.rates), compiled: the accelerometer's once per frame."""
    out = np.empty(16)
    _rates_into(state, (ts, tr, trpm), row, ideal_fins, out)
    return out


# The compiled entry points (numba.njit); the functions above them are registered jitable, and
# INTRINSICS generate their LLVM IR themselves (their code is hashed into the cache key as well).
KERNELS = (_step_all, _step_surface, _period_one, _rates_one)
INTRINSICS = (_column,)


def _code_names(code: types.CodeType):
    """The global names a code object and the code nested in it read."""
    yield from code.co_names
    for const in code.co_consts:
        if isinstance(const, types.CodeType):
            yield from _code_names(const)


def compiled_sources() -> list[Path]:
    """The source files of the kernel and of every function compiled into it."""
    # cast: every one is a Python function of this package, read from its .py file (never None here).
    return sorted({Path(cast(str, inspect.getsourcefile(f))) for f in (*COMPILED, *KERNELS)})


def compiled_constants() -> list[str]:
    """'module.name=value' of every constant global the compiled functions read (frozen into the
    machine code at compile time)."""
    constants = set()
    for f in (*COMPILED, *KERNELS):
        for name in set(_code_names(f.__code__)):
            value = f.__globals__.get(name)
            if isinstance(value, (bool, int, float, str, tuple)):
                constants.add(f"{f.__module__}.{name}={value!r}")
    return sorted(constants)


@functools.cache
def source_digest() -> str:
    """sha256 of what the kernel's machine code depends on besides its signature and the CPU (which
    numba's index key holds): the source files of the kernel and of every function compiled into it, their
    code objects as imported (bytecode, constants, names; marshal), the value of every constant global they
    read, and the versions of Python, numba, llvmlite and numpy."""
    digest = hashlib.sha256()

    def add(text) -> None:
        digest.update(text if isinstance(text, bytes) else str(text).encode())
        digest.update(b"\0")

    for version in (sys.version, numba.__version__, llvmlite.__version__, np.__version__):
        add(version)
    for path in compiled_sources():
        add(path.name)
        add(path.read_bytes())
    for f in (*COMPILED, *KERNELS, *(i._defn for i in INTRINSICS)):
        add(marshal.dumps(f.__code__.replace(co_filename=f.__module__)))
    for constant in compiled_constants():
        add(constant)
    return digest.hexdigest()


class _SourceKeyedLocator(_CacheLocator):
    """The cache folder taipan-batch-<digest> under NUMBA_CACHE_DIR, or else under this package's
    __pycache__; the digest is also the index's freshness stamp."""

    def __init__(self, py_func, py_file):
        self._lineno = py_func.__code__.co_firstlineno
        self._digest = source_digest()
        base = _NUMBA_CONFIG.CACHE_DIR or os.path.join(os.path.dirname(py_file), "__pycache__")
        self._cache_path = os.path.join(base, f"taipan-batch-{self._digest[:20]}")

    def get_cache_path(self):
        return self._cache_path

    def get_source_stamp(self):
        return self._digest

    def get_disambiguator(self):
        return str(self._lineno)

    @classmethod
    def from_function(cls, py_func, py_file):
        self = cls(py_func, py_file)
        try:
            self.ensure_cache_path()
        except OSError:          # not writable: numba then compiles in memory (no locator, no cache)
            return None
        return self


class _SourceKeyedImpl(CompileResultCacheImpl):
    _locator_classes = [_SourceKeyedLocator]


class _SourceKeyedCache(FunctionCache):
    _impl_class = _SourceKeyedImpl


@functools.cache
def compiled(py_func):
    """The numba dispatcher of one of KERNELS, one per process. Its machine code is loaded from the
    source-keyed cache when there (no fastmath: bit for bit the one-vehicle path's operations)."""
    dispatcher = numba.njit(py_func, error_model="numpy")      # as COMPILED, no exception exits
    # NUMBA_CACHE_LOCATOR_CLASSES would replace our locator inside numba; then compile in memory only.
    if not _NUMBA_CONFIG.CACHE_LOCATOR_CLASSES:
        try:
            dispatcher._cache = _SourceKeyedCache(dispatcher.py_func)
        except RuntimeError:     # no writable cache folder
            pass
    return dispatcher


def kernel():
    """The compiled submerged batch step (_step_all's arguments) -> states."""
    return compiled(_step_all)


def batch_step(states, commands, base, index, table, h, ideal_fins, substeps=1):
    """The batch steps (BatchStepper, TaipanModel.rk4_step): _step_all, then, if some run has its free
    surface on, _step_surface over its result. Two kernels, so that a batch without the surface (a
    campaign's) neither compiles nor loads the surface's, which took as long to compile as the rest."""
    out = call(kernel(), states, commands, base, index, table, h, ideal_fins, substeps)
    if base[SURFACE] or (index == SURFACE).any():
        call(compiled(_step_surface), states, commands, base, index, table, h, ideal_fins, substeps, out)
    return out


@contextlib.contextmanager
def compile_lock(dispatcher):
    """Held around a kernel's first call in a process: a process that finds its cache empty compiles while
    the others wait, then load what it wrote, where each would have compiled the same machine code (a
    campaign's workers, the suite's: 10-20 s of CPU each for the batch kernel). An flock on a file in the
    kernel's cache folder, one a kernel (so that one's compile does not hold up another's load): released
    when its holder exits, whatever the way; nothing held without a cache."""
    folder = getattr(getattr(dispatcher, "_cache", None), "cache_path", None)
    if folder is None:
        yield
        return
    try:
        lock = open(os.path.join(folder, f"compile-{dispatcher.py_func.__name__}.lock"), "a")
    except OSError:      # a read-only cache folder: numba compiles in memory, with nothing to share
        yield
        return
    with lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        yield


def call(dispatcher, *args):
    """A kernel's call (BatchStepper, TaipanModel.rk4_step): under compile_lock while this process has no
    machine code for it yet (its dispatcher's overloads empty: nothing compiled or loaded), plain after."""
    if dispatcher.overloads:
        return dispatcher(*args)
    with compile_lock(dispatcher):
        return dispatcher(*args)
