"""Compiled kernels: numba's ``njit`` with an on-disk cache, and the DOP853 the validations run.

JIT without surprises
---------------------
* Every compiled entry point is ``numba.njit(cache=True, nogil=True)`` (:func:`jit`): run
  without the interpreter lock (they touch no Python object), its machine code
  is written to numba's cache on first use and loaded from it by later processes. The
  kernels it calls (the ``*_terms`` functions of :mod:`planner.core.chained`,
  :mod:`planner.arm.transform`, :mod:`planner.arm.kinematics`, :mod:`planner.arm.dynamics`,
  :mod:`planner.arm.pointwise`) are the very Python functions the numpy and float paths
  run, made callable from compiled code by :func:`jitable` (numba's ``register_jitable``):
  no formula is restated for numba. A kernel that takes ``xp`` gets the ``math`` module,
  which numba compiles as it does ``math.sin``.
* Cache directory: numba reads ``NUMBA_CACHE_DIR`` once, when numba is first imported;
  unset, the cache lives in each module's ``__pycache__`` (or numba's user-wide cache if
  that is not writable). The planner reads no environment: the service sets
  ``NUMBA_CACHE_DIR`` from its ``HOLOPLAN_NUMBA_CACHE_DIR`` setting *before* importing the
  planner (or numba).
* Staleness: numba keys a cached function on its own source file only, so an edit to a
  kernel it calls from another file would load stale machine code. :func:`source_stamp`
  (a hash of every ``.py`` file of ``planner.core`` and ``planner.arm``, where all the
  kernels live) is added to the key of every planner function, so an edit there
  recompiles every planner kernel, and nothing else does.
* Compile once per process, on first use, for one signature per entry point: callers
  pass fresh (C-contiguous, writable) float64 and int64 arrays and Python floats only; a
  read-only array (a frozen plan's) would be a new signature, so the callers copy.
  :func:`warm_up` compiles (or loads) every registered kernel on tiny inputs and says
  how long it took.

DOP853
------
:func:`dop853_pieces` is scipy's ``solve_ivp(method="DOP853")`` transcribed for numba
(the Dormand-Prince 8(5,3) pair with scipy's own tableau, error norm, step-size control,
initial step selection and 7th-order dense output for the output times), run over
consecutive pieces and restarted at every boundary with a fresh initial step, as
:func:`planner.core.simulate.integrate_pieces` runs scipy. One difference: a piece
restarts from the state of its last step, not from the dense output at its end, so a
piece whose last step holds no output time costs 3 evaluations fewer than in scipy.
scipy stays the reference: the tests check both agree to the tolerances' order.
"""

from __future__ import annotations

import hashlib
import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any, TypeVar, cast

import numba
import numpy as np
from numba.core import caching
from numba.extending import register_jitable
from numpy.typing import NDArray
from scipy.integrate._ivp import dop853_coefficients as _tableau

from planner.core.chained import response
from planner.core.plan import ChainedPlan

__all__ = [
    "BUDGET_SPENT",
    "DONE",
    "PAUSED",
    "RHS_FAILED",
    "STEP_TOO_SMALL",
    "KernelCache",
    "clenshaw",
    "dop853_pieces",
    "jit",
    "jit_inline",
    "jitable",
    "kernel_cache",
    "plan_state_terms",
    "plan_tables",
    "register_warm_up",
    "source_stamp",
    "warm_up",
]

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]

_F = TypeVar("_F", bound=Callable[..., Any])


_OPTIONS: dict[str, Any] = {"error_model": "numpy"}
"""Floating-point semantics of numpy (x / 0 is inf or nan, not ZeroDivisionError), as the
numpy and scipy paths the kernels must agree with."""


_DISPATCHERS: list[Any] = []
"""Every compiled entry point (:func:`jit`, :func:`jit_inline`), for :func:`kernel_cache`."""


def jit(function: _F) -> _F:
    """``numba.njit(cache=True, nogil=True)``, typed for mypy: a compiled entry point.

    ``nogil``: the kernels touch no Python object, so they run without the interpreter
    lock: plans in other threads run meanwhile (on other cores), and the server's event
    loop answers while a long kernel runs.
    """
    dispatcher = numba.njit(cache=True, nogil=True, **_OPTIONS)(function)
    _DISPATCHERS.append(dispatcher)
    return cast(_F, dispatcher)


def jit_inline(function: _F) -> _F:
    """:func:`jit` inlined into its compiled callers (a right-hand side: no call, no
    reference counting of its array arguments per evaluation)."""
    dispatcher = numba.njit(cache=True, nogil=True, inline="always", **_OPTIONS)(function)
    _DISPATCHERS.append(dispatcher)
    return cast(_F, dispatcher)


@dataclass(frozen=True)
class KernelCache:
    """What the compiled kernels of this process cost so far (:func:`kernel_cache`).

    Attributes
    ----------
    compiled : int
        Kernel signatures compiled in this process (not found in the cache: a first start,
        or the planner's source changed).
    loaded : int
        Kernel signatures loaded from the cache.
    directories : tuple of str
        The cache directories in use (numba's ``NUMBA_CACHE_DIR``, else each module's
        ``__pycache__``).
    """

    compiled: int
    loaded: int
    directories: tuple[str, ...]


def kernel_cache() -> KernelCache:
    """How many kernel signatures were compiled and how many loaded from the cache, and
    where the cache is: read from numba's per-kernel statistics (no I/O)."""
    compiled = loaded = 0
    directories: set[str] = set()
    for dispatcher in _DISPATCHERS:
        stats = dispatcher.stats
        compiled += len(stats.cache_misses)
        loaded += len(stats.cache_hits)
        if stats.cache_path:
            directories.add(str(stats.cache_path))
    return KernelCache(compiled, loaded, tuple(sorted(directories)))


_JITABLE: set[Callable[..., Any]] = set()
"""Functions :func:`jitable` has registered."""


def jitable(function: _F) -> _F:
    """The same Python function, also callable from compiled code (``register_jitable``).

    It is compiled into each compiled caller (and cached with it); Python callers keep
    calling the plain function.
    """
    if function not in _JITABLE:  # once: a second registration would add a second overload
        register_jitable(**_OPTIONS)(function)
        _JITABLE.add(function)
    return function


# --- cache key: the whole planner's source ---------------------------------------------------

_PLANNER = Path(__file__).resolve().parent.parent
_KERNEL_PACKAGES = ("core", "arm")
"""Where the kernels live (the packages below the options layer)."""
_stamp: str | None = None


def source_stamp() -> str:
    """SHA-256 of the ``.py`` files of ``planner.core`` and ``planner.arm`` (once per process)."""
    global _stamp
    if _stamp is None:
        digest = hashlib.sha256()
        paths = [p for package in _KERNEL_PACKAGES for p in (_PLANNER / package).glob("*.py")]
        for path in sorted(paths):
            digest.update(str(path.relative_to(_PLANNER)).encode())
            digest.update(path.read_bytes())
        _stamp = digest.hexdigest()
    return _stamp


def _in_planner(py_file: str) -> bool:
    try:
        Path(py_file).resolve().relative_to(_PLANNER)
    except ValueError:
        return False
    return True


class _PlannerStamp:
    """Locator mixin: a planner function's cache is keyed on the whole planner's source."""

    def get_source_stamp(self) -> object:
        own = super().get_source_stamp()  # type: ignore[misc]
        return (own, source_stamp())

    @classmethod
    def from_function(cls, py_func: Any, py_file: str) -> Any:
        if not _in_planner(py_file):
            return None
        return super().from_function(py_func, py_file)  # type: ignore[misc]


class _UserProvidedLocator(_PlannerStamp, caching.UserProvidedCacheLocator):
    """``NUMBA_CACHE_DIR`` (when set), planner-stamped."""


class _InTreeLocator(_PlannerStamp, caching.InTreeCacheLocator):
    """The module's ``__pycache__``, planner-stamped."""


class _UserWideLocator(_PlannerStamp, caching.UserWideCacheLocator):
    """numba's user-wide cache directory, planner-stamped."""


def _install_locators() -> None:
    classes = caching.CacheImpl._locator_classes
    if _UserProvidedLocator not in classes:
        classes[:0] = [_UserProvidedLocator, _InTreeLocator, _UserWideLocator]


_install_locators()


# --- warm-up -------------------------------------------------------------------------------

_WARM_UPS: dict[str, Callable[[], object]] = {}


def register_warm_up(name: str, function: Callable[[], object]) -> None:
    """Make :func:`warm_up` run ``function`` (which calls some kernels on tiny inputs)."""
    _WARM_UPS[name] = function


def warm_up() -> float:
    """Compile (or load from numba's cache) every registered kernel; seconds it took.

    Every module of the planner that has compiled kernels registers them when imported,
    and importing ``planner.core.compiled`` imports the whole ``planner`` package first,
    so all are registered. Later calls find everything compiled and return at once.
    """
    t0 = time.perf_counter()
    for function in _WARM_UPS.values():
        function()
    return time.perf_counter() - t0


# --- Chebyshev series --------------------------------------------------------------------------


@jitable
def clenshaw(c: Any, n: int, x: float) -> float:
    """``sum_{k < n} c[k] T_k(x)`` by Clenshaw's recurrence (``c``: list or 1-D array)."""
    b1 = 0.0
    b2 = 0.0
    x2 = 2.0 * x
    for k in range(n - 1, 0, -1):
        b1, b2 = c[k] + x2 * b1 - b2, b1
    result: float = c[0] + x * b1 - b2
    return result


# --- DOP853, scipy's solver transcribed ------------------------------------------------------

_N_STAGES = _tableau.N_STAGES


def _constant(array: FloatArray) -> Any:
    """A tableau array as nested tuples: numba compiles them in as constants (cacheable)."""
    return tuple(_constant(row) for row in array) if array.ndim > 1 else tuple(array.tolist())


_A = _constant(_tableau.A[:_N_STAGES, :_N_STAGES])
_B = _constant(_tableau.B)
_C = _constant(_tableau.C[:_N_STAGES])
_E3 = _constant(_tableau.E3)
_E5 = _constant(_tableau.E5)
_D = _constant(_tableau.D)
_A_EXTRA = _constant(_tableau.A[_N_STAGES + 1 :])
_C_EXTRA = _constant(_tableau.C[_N_STAGES + 1 :])
_N_EXTENDED = _tableau.N_STAGES_EXTENDED
_SAFETY = 0.9
_MIN_FACTOR = 0.2
_MAX_FACTOR = 10.0
_ERROR_EXPONENT = -1.0 / 8.0  # -1 / (error estimator order 7 + 1)

DONE = 0
""":func:`dop853_pieces` integrated every piece."""
PAUSED = 1
"""It spent its evaluations for this call (``chunk``): call again to resume."""
STEP_TOO_SMALL = 2
"""The step size fell below 10 ulps of ``t`` (scipy's "Required step size is less ...")."""
BUDGET_SPENT = 3
"""The next evaluation would exceed ``max_evals``."""
RHS_FAILED = 16
"""A right-hand side returned code ``k != 0``: the run returns ``RHS_FAILED + k``."""

# counters: piece, piece started (0/1), evaluations in total, next output index
_PIECE, _STARTED, _NFEV, _OUT = 0, 1, 2, 3
# work: t, |h|, time of the failure
_T, _H, _FAIL_T = 0, 1, 2


@jitable
def _rms(x: FloatArray, scale: FloatArray) -> float:
    total = 0.0
    for i in range(x.size):
        v = x[i] / scale[i]
        total += v * v
    return math.sqrt(total / x.size)


@jit_inline  # inlined into the driver: no call per stage
def _stage(
    k: FloatArray, weights: FloatArray, stages: int, y: FloatArray, h: float, out: FloatArray
) -> None:  # pragma: no cover - compiled
    """``out = y + (sum_{j < stages} weights[j] k[j]) h``, each component's sum over j in
    ascending order (the loop over components innermost, so it vectorises)."""
    n = y.size
    for i in range(n):
        out[i] = 0.0
    for j in range(stages):
        a = weights[j]
        for i in range(n):
            out[i] += k[j, i] * a
    for i in range(n):
        out[i] = y[i] + out[i] * h


def dop853_pieces(fun: Callable[..., int]) -> Callable[..., int]:
    """The DOP853 driver ``run(args, bounds, ...)`` on the compiled right-hand side ``fun``.

    ``fun`` (a :func:`jit` function) is compiled into the driver as a direct call (a
    driver taking ``fun`` as an argument would hold its address, which numba cannot
    cache). Call the driver from a :func:`jit` entry point; the driver's documentation
    follows.
    """

    def run(
        args: Any,
        bounds: FloatArray,
        t_out: FloatArray,
        states: FloatArray,
        y: FloatArray,
        f: FloatArray,
        work: FloatArray,
        counters: IntArray,
        rtol: float,
        atol: float,
        max_evals: int,
        chunk: int,
    ) -> int:  # pragma: no cover - compiled; tested against scipy
        """DOP853 over consecutive pieces, as scipy's ``solve_ivp`` with ``t_eval``; resumable.

        ``fun(piece, t, y, out, args) -> int`` (the right-hand side given to
        :func:`dop853_pieces`) writes dy/dt into ``out`` and returns 0 (or a
        failure code ``k > 0``: the run stops and returns ``RHS_FAILED + k``, the time in
        ``work[2]``). Piece ``p`` spans ``bounds[p] = (t_start, t_end)`` and starts from the
        state at the end of piece ``p - 1`` (``y`` on entry for the first); the state is
        written into ``states[i]`` for every ``t_out[i]`` in ``(t_start, t_end]`` (sorted
        ``t_out``), by the dense output of the step that covers it.

        The solver's state lives in the arguments, so a run returning :data:`PAUSED` (after
        ``chunk`` evaluations) resumes where it stopped when called again: ``y`` and ``f``
        (the state and its derivative), ``work = (t, |h|, failure time)`` and ``counters =
        (piece, started, evaluations, next output)``, all zero on the first call except
        ``y``. ``max_evals`` bounds the evaluations of the whole run.

        Returns :data:`DONE`, :data:`PAUSED`, :data:`STEP_TOO_SMALL`, :data:`BUDGET_SPENT` or
        ``RHS_FAILED + k``.
        """
        n = y.size
        n_pieces = bounds.shape[0]
        a_main = np.array(_A)
        b_main = np.array(_B)
        c_main = np.array(_C)
        e3_weights = np.array(_E3)
        e5_weights = np.array(_E5)
        d_dense = np.array(_D)
        a_extra = np.array(_A_EXTRA)
        c_extra = np.array(_C_EXTRA)
        k_ext = np.empty((_N_EXTENDED, n))
        y_new = np.empty(n)
        y_stage = np.empty(n)
        scale = np.empty(n)
        err = np.empty(n)
        err3 = np.empty(n)
        dense = np.empty((7, n))
        spent = 0
        while counters[_PIECE] < n_pieces:
            p = counters[_PIECE]
            t_start = bounds[p, 0]
            t_end = bounds[p, 1]
            if counters[_STARTED] == 0:
                # scipy's OdeSolver.__init__: f(t0, y0), then select_initial_step.
                if counters[_NFEV] + 2 > max_evals:
                    return BUDGET_SPENT
                code = fun(p, t_start, y, f, args)
                counters[_NFEV] += 1
                spent += 1
                if code != 0:
                    work[_FAIL_T] = t_start
                    return RHS_FAILED + code
                interval = abs(t_end - t_start)
                h_abs = 0.0
                if interval > 0.0:
                    for i in range(n):
                        scale[i] = atol + abs(y[i]) * rtol
                    d0 = _rms(y, scale)
                    d1 = _rms(f, scale)
                    h0 = 1e-6 if (d0 < 1e-5 or d1 < 1e-5) else 0.01 * d0 / d1
                    h0 = min(h0, interval)
                    for i in range(n):
                        y_stage[i] = y[i] + h0 * f[i]
                    code = fun(p, t_start + h0, y_stage, err, args)
                    counters[_NFEV] += 1
                    spent += 1
                    if code != 0:
                        work[_FAIL_T] = t_start + h0
                        return RHS_FAILED + code
                    for i in range(n):
                        err[i] = err[i] - f[i]
                    d2 = _rms(err, scale) / h0
                    if d1 <= 1e-15 and d2 <= 1e-15:
                        h1 = max(1e-6, h0 * 1e-3)
                    else:
                        h1 = (0.01 / max(d1, d2)) ** (1.0 / 8.0)
                    h_abs = min(100.0 * h0, h1, interval)
                work[_T] = t_start
                work[_H] = h_abs
                counters[_STARTED] = 1
                index = counters[_OUT]
                while index < t_out.size and t_out[index] <= t_start:
                    index += 1
                counters[_OUT] = index
            while work[_T] < t_end:
                if spent >= chunk:
                    return PAUSED
                t = work[_T]
                min_step = 10.0 * abs(np.nextafter(t, np.inf) - t)
                h_abs = max(work[_H], min_step)
                rejected = False
                while True:
                    if h_abs < min_step:
                        work[_FAIL_T] = t
                        return STEP_TOO_SMALL
                    if counters[_NFEV] + _N_STAGES > max_evals:
                        return BUDGET_SPENT
                    t_new = min(t + h_abs, t_end)
                    h = t_new - t
                    h_abs = abs(h)
                    # rk_step: stages 1..11, then f(t + h, y_new) as stage 12.
                    for i in range(n):
                        k_ext[0, i] = f[i]
                    for s in range(1, _N_STAGES):
                        _stage(k_ext, a_main[s], s, y, h, y_stage)
                        code = fun(p, t + c_main[s] * h, y_stage, k_ext[s], args)
                        if code != 0:
                            work[_FAIL_T] = t + c_main[s] * h
                            return RHS_FAILED + code
                    _stage(k_ext, b_main, _N_STAGES, y, h, y_new)
                    code = fun(p, t + h, y_new, k_ext[_N_STAGES], args)
                    counters[_NFEV] += _N_STAGES
                    spent += _N_STAGES
                    if code != 0:
                        work[_FAIL_T] = t + h
                        return RHS_FAILED + code
                    for i in range(n):
                        err[i] = 0.0
                        err3[i] = 0.0
                    for j in range(_N_STAGES + 1):
                        w5 = e5_weights[j]
                        w3 = e3_weights[j]
                        for i in range(n):
                            err[i] += k_ext[j, i] * w5
                            err3[i] += k_ext[j, i] * w3
                    for i in range(n):
                        scale[i] = atol + max(abs(y[i]), abs(y_new[i])) * rtol
                        err[i] = err[i] / scale[i]
                        err3[i] = err3[i] / scale[i]
                    err5_sq = 0.0
                    err3_sq = 0.0
                    for i in range(n):
                        err5_sq += err[i] * err[i]
                        err3_sq += err3[i] * err3[i]
                    if err5_sq == 0.0 and err3_sq == 0.0:
                        error_norm = 0.0
                    else:
                        error_norm = abs(h) * err5_sq / math.sqrt((err5_sq + 0.01 * err3_sq) * n)
                    if error_norm < 1.0:
                        if error_norm == 0.0:
                            factor = _MAX_FACTOR
                        else:
                            factor = min(_MAX_FACTOR, _SAFETY * error_norm**_ERROR_EXPONENT)
                        if rejected:
                            factor = min(1.0, factor)
                        h_abs *= factor
                        break
                    h_abs *= max(_MIN_FACTOR, _SAFETY * error_norm**_ERROR_EXPONENT)
                    rejected = True
                # Outputs in (t, t_new]: scipy's dense output (three more stages).
                index = counters[_OUT]
                if index < t_out.size and t_out[index] <= t_new:
                    if counters[_NFEV] + 3 > max_evals:
                        return BUDGET_SPENT
                    for s in range(_N_STAGES + 1, _N_EXTENDED):
                        row = s - _N_STAGES - 1
                        _stage(k_ext, a_extra[row], s, y, h, y_stage)
                        code = fun(p, t + c_extra[row] * h, y_stage, k_ext[s], args)
                        if code != 0:
                            work[_FAIL_T] = t + c_extra[row] * h
                            return RHS_FAILED + code
                    counters[_NFEV] += 3
                    spent += 3
                    for i in range(n):
                        delta = y_new[i] - y[i]
                        dense[0, i] = delta
                        dense[1, i] = h * k_ext[0, i] - delta
                        dense[2, i] = 2.0 * delta - h * (k_ext[_N_STAGES, i] + k_ext[0, i])
                        for r in range(4):
                            acc = 0.0
                            for j in range(_N_EXTENDED):
                                acc += d_dense[r, j] * k_ext[j, i]
                            dense[3 + r, i] = h * acc
                    while index < t_out.size and t_out[index] <= t_new:
                        x = (t_out[index] - t) / h
                        for i in range(n):
                            value = 0.0
                            for r in range(7):
                                value += dense[6 - r, i]
                                value *= x if r % 2 == 0 else 1.0 - x
                            states[index, i] = value + y[i]
                        index += 1
                    counters[_OUT] = index
                for i in range(n):
                    y[i] = y_new[i]
                    f[i] = k_ext[_N_STAGES, i]
                work[_T] = t_new
                work[_H] = h_abs
            counters[_PIECE] += 1
            counters[_STARTED] = 0
        return DONE

    return jitable(run)


# --- the chained form's closed form at one time (the arm's check needs it per evaluation) ----

jitable(response)


@jitable
def plan_state_terms(
    starts: FloatArray,
    coefficients: FloatArray,
    states: FloatArray,
    omega: float,
    duration: float,
    t: float,
) -> tuple[tuple[float, float, float], tuple[float, float, float], tuple[float, float]]:
    """:meth:`planner.core.plan.ChainedPlan.state_at` on the plan's tables (:func:`plan_tables`).

    The same lookup (the segment starting at or before ``t``; the final state and the
    last segment's cos coefficients exactly at ``duration``) around the same closed form
    (:func:`planner.core.chained.response`). Needs at least one segment.
    """
    last = starts.size - 1
    index = int(min(max(int(np.searchsorted(starts, t, side="right")) - 1, 0), last))
    tau = t - starts[index]
    wt = omega * tau
    z = states[index]
    a = coefficients[index]
    x1, x2, x3, v1, v2, v3, u1, u2 = response(
        (z[0], z[1], z[2], z[3], z[4], z[5]),
        (a[0], a[1], a[2], a[3]),
        omega,
        tau,
        math.sin(wt),
        math.cos(wt),
    )
    if t == duration:  # sin = 0, cos = 1 exactly
        z = states[last + 1]
        x1, x2, x3, v1, v2, v3 = z[0], z[1], z[2], z[3], z[4], z[5]
        u1, u2 = coefficients[last, 2], coefficients[last, 3]
    return (x1, x2, x3), (v1, v2, v3), (u1, u2)


def plan_tables(plan: ChainedPlan) -> tuple[FloatArray, FloatArray, FloatArray, float, float]:
    """``(starts (S,), (A1, A2, B1, B2) (S, 4), boundary states (S + 1, 6), omega, duration)``."""
    segments = plan.segments
    starts = np.array([s.t_start for s in segments], dtype=np.float64)
    coefficients = np.array([(*s.u_sin, *s.u_cos) for s in segments], dtype=np.float64)
    states = np.array(plan.segment_states, dtype=np.float64)  # C and writable
    return starts, coefficients.reshape(-1, 4), states, float(plan.omega), float(plan.duration)
