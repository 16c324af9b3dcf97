"""Compilation switch for the small numeric kernels.

The hot kernels (cone conversions, mode enumeration) are written once, in plain
loops over float64 arrays, and compiled with numba when it is importable. Compiled
code is cached next to the sources, so only the first run on a machine pays the
compile time. ``NUMBA_DISABLE_JIT=1`` runs the very same functions as Python.

Kernels pass named structures to each other as ``typing.NamedTuple`` s of arrays
(:class:`~planner_service.core.cones.ConeArrays`, ...), which numba compiles to plain
structs. Two costs to know: numba's dispatcher types NamedTuple *arguments from
Python* in Python (about 1 µs per structure, arrays are typed in C), so the few
kernels called per mode from Python take arrays; and a NamedTuple passed to a
compiled call pays an atomic reference-count update per array. A profile of a cold
cube-palm selection put ``NRT_incref``/``NRT_decref`` at about 40–60 % of the time
inside the kernels. Two things help: writing an innermost loop out over scalars or
tuples (``cones._add_crosses``: the 81-pair meet test went from 117 to 28 µs), and
inlining (``inline=True``) the inner steps that take a whole
:class:`~planner_service.core.cones.ConeWork` (nine arrays), which removes most of
their updates (13 ``C_m`` intersections: 29 → 18 µs). Inlining every step costs compile
time instead; the steps a batch calls once per cone (``_generated_cone``,
``_intersection_into``, ``_halfspace_into``) stay calls. A third thing helps most:
:func:`borrowed`. The batch kernels of Algorithm 1 build their cones in views that
carry no reference count, and read their arguments through such views; gdb breakpoints
on ``NRT_incref`` then counted about 570 atomic increments per cube-palm-rough
selection instead of 3,600, and a cold selection took 15–20 % less time.

When kernels are compiled: loading the compiled kernels costs a process about
0.5–1 s (numba's start-up, which imports scipy.linalg, then each cached kernel), while
interpreted they plan a bundled scene in a few tens of milliseconds. So a process runs
its kernels interpreted until it has spent :data:`COMPILE_AFTER_SECONDS` in them, then
compiles all of them at once (:func:`compile_kernels`); a one-shot command never pays
numba, a long-running one pays it once. Both tiers give the same modes and statuses;
their floats are mostly the same bits, but some answers differ in the last bit (one
ulp) of the hybrid servoing's ``R_a`` and velocity rows, from the matrix products'
summation order (one of the six bundled scenes, cube-palm-narrow; about 6 % of
perturbed scenes), and in 2 of 659 checked answers a margin differs by a few ulps
(tests/test_batch.py compares every bundled answer, floats within 4 ulps). To keep
the tiers this close, kernels loop in a fixed order,
call the C library's ``math`` functions (``math.asin``, not ``np.arcsin``: numpy's own
vectorized versions differ from the C library in the last bit) and, for ``eigh`` and
``lstsq``, the same LAPACK routines (numpy's OpenBLAS interpreted, scipy's compiled;
they agree today, which that test would notice stop). ``PLANNER_SERVICE_JIT`` chooses
the policy: ``lazy`` (default), ``eager`` (compile at the first kernel call) or ``off``
(never compile; also what ``NUMBA_DISABLE_JIT=1`` means). Long-running programs call
:func:`compile_kernels` at start so no request pays the switch
(:meth:`~planner_service.core.local.LocalPlanner.warm_up`, run by the server, does).

Cache freshness: numba keys a cached kernel on its own source file only, but a
kernel embeds the compiled code of the kernels it calls, which live in other files
(modes and margins call into cones). A stale cache then runs old code, and when the
old and new code are loaded into one process they can even clash (a segfault was
seen after editing cones.py alone). So every kernel's cache here is keyed on the
contents of *all* kernel modules (:data:`KERNEL_MODULES`): editing any of them
recompiles all kernels once.
"""

from __future__ import annotations

import functools
import hashlib
import importlib
import logging
import os
import sys
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any, overload

F = Callable[..., Any]

#: The modules of this package that define kernels; any change to one of them
#: invalidates every cached kernel (see the module docstring).
KERNEL_MODULES = (
    "_jit.py",
    "algorithm1.py",
    "batch.py",
    "cones.py",
    "force_choice.py",
    "hybrid_servoing.py",
    "margin_gradient.py",
    "margins.py",
    "modes.py",
)

#: Interpreted kernel time (s) after which a ``lazy`` process compiles its kernels:
#: about a third of what compiling costs, so a process that has planned for this long
#: is expected to go on (a fresh ``select`` of a bundled scene spends ~0.03 s).
COMPILE_AFTER_SECONDS = 0.3

#: The compile policies ``PLANNER_SERVICE_JIT`` may name (module docstring).
POLICIES = ("lazy", "eager", "off")

#: Logged once per process (INFO, logger ``planner_service.core._jit``) when a kernel
#: is about to be compiled because its on-disk cache has no code for it (a first run,
#: or a kernel module changed); loads from the cache say nothing. The command lines
#: print it on stderr (:func:`print_compile_notice`); a library stays silent unless its
#: logging is configured.
COLD_COMPILE_NOTICE = "compiling numeric kernels (once, about a minute) ..."
_log = logging.getLogger(__name__)
_announced = False


def _cache_miss() -> None:
    """A kernel missed the cache: numba compiles it next (the notice, once)."""
    global _announced
    if not _announced:
        _announced = True
        _log.info(COLD_COMPILE_NOTICE)


#: Set to "1" by :func:`print_compile_notice`: the processes the command starts (planner
#: processes compile in their own) print the notice too.
NOTICE_ENV = "PLANNER_SERVICE_COMPILE_NOTICE"


def print_compile_notice() -> None:
    """Print :data:`COLD_COMPILE_NOTICE` on stderr when it is logged, in this process and
    the processes it starts (for the CLIs; idempotent)."""
    os.environ[NOTICE_ENV] = "1"
    if any(getattr(h, "_compile_notice", False) for h in _log.handlers):
        return
    handler = logging.StreamHandler(sys.stderr)
    handler.setFormatter(logging.Formatter("%(message)s"))
    handler._compile_notice = True  # type: ignore[attr-defined]
    _log.addHandler(handler)
    _log.setLevel(logging.INFO)
    _log.propagate = False  # a command's own logging set-up does not print it twice


if os.environ.get(NOTICE_ENV) == "1":  # started by a command line
    print_compile_notice()

_HERE = Path(__file__).resolve().parent
_stamp: bytes | None = None


def kernel_sources_stamp() -> bytes:
    """SHA-256 over the sources of :data:`KERNEL_MODULES` (computed once per process)."""
    global _stamp
    if _stamp is None:
        h = hashlib.sha256()
        for name in KERNEL_MODULES:
            h.update(name.encode())
            h.update((_HERE / name).read_bytes())
        _stamp = h.digest()
    return _stamp


def _policy() -> str:
    if os.environ.get("NUMBA_DISABLE_JIT", "0") not in ("", "0"):
        return "off"
    value = os.environ.get("PLANNER_SERVICE_JIT", "lazy").strip().lower() or "lazy"
    if value not in POLICIES:
        raise ValueError(
            f"environment: PLANNER_SERVICE_JIT: must be one of {', '.join(POLICIES)}, got {value!r}"
        )
    return value


_POLICY = _policy()
_compiled = False  # every kernel name rebound to its compiled dispatcher
_depth = 0  # > 0 while an interpreted kernel runs (nested calls are not timed)
_spent = 0.0  # interpreted kernel time so far (s)
_lock = threading.Lock()
_KERNELS: list[Kernel] = []
_numba_compile: Callable[[F, bool], Any] | None = None


def _numba() -> Callable[[F, bool], Any] | None:
    """The compiler (numba, with the all-sources cache stamp), imported on first use."""
    global _numba_compile
    if _numba_compile is None:
        try:
            import numba
            from numba.core import caching
        except ImportError:  # pragma: no cover - numba is a declared dependency
            return None

        class _AllKernelSources:
            """Locator mixin: the freshness stamp covers every kernel module."""

            def get_source_stamp(self) -> bytes:
                return kernel_sources_stamp()

        locators = [
            type(f"_Kernel{base.__name__}", (_AllKernelSources, base), {})
            for base in caching.CompileResultCacheImpl._locator_classes
        ]

        class _KernelCacheImpl(caching.CompileResultCacheImpl):
            _locator_classes = locators  # type: ignore[assignment]

        class _KernelCache(caching.FunctionCache):
            _impl_class = _KernelCacheImpl

            def load_overload(self, sig: Any, target_context: Any) -> Any:
                data = super().load_overload(sig, target_context)
                if data is None:  # not cached: numba compiles it now
                    _cache_miss()
                return data

        from numba.extending import typeof_impl

        @typeof_impl.register(Kernel)
        def _typeof_kernel(val: Kernel, c: Any) -> Any:
            # A compiled caller that still finds the Python-side object (a reference
            # kept outside module globals) calls the dispatcher behind it.
            return typeof_impl(val.dispatcher(), c)

        _register_borrowed()

        def compile_one(func: F, inline: bool) -> Any:
            dispatcher = numba.njit(nogil=True, inline="always" if inline else "never")(func)
            dispatcher._cache = _KernelCache(func)  # type: ignore[attr-defined]  # cache=True, our stamp
            return dispatcher

        _numba_compile = compile_one
    return _numba_compile


def borrowed(a: Any) -> Any:
    """``a`` itself in Python; in compiled code, a view of ``a``'s memory (same data,
    shape and strides) that numba does not reference-count.

    Every array a compiled kernel binds to a variable, slices, passes to a call or takes
    out of a NamedTuple costs numba an atomic increment and a decrement of the array's
    reference count (its ``meminfo``); a view with no ``meminfo`` costs neither (numba
    tests for it and skips the update). In the batch kernels these updates took about
    40 % of the time (the module docstring). The rules of use:

    * the array viewed must outlive every use of the view: an argument of the kernel
      (the caller holds it for the whole call), or a local array whose last use,
      :func:`keep_alive`, comes after the views' last use;
    * a borrowed view never leaves the kernel: it is not returned, nor stored in a
      result (nothing else would keep its memory).

    ``tests/test_borrowed.py`` checks the view, and that the batch kernels using it give
    the same answers with freed memory unmapped or overwritten (glibc's malloc settings;
    a missing :func:`keep_alive` then crashes the process).
    """
    return a


def keep_alive(a: Any) -> None:
    """Nothing: a use of ``a`` (any value) that keeps it, and so the views
    :func:`borrowed` from it, alive up to this point of a compiled kernel."""


def _register_borrowed() -> None:
    """The compiled versions of :func:`borrowed` and :func:`keep_alive`."""
    from numba.core import types
    from numba.extending import intrinsic, overload

    @intrinsic
    def _borrow(typingctx: Any, a: Any) -> Any:
        if not isinstance(a, types.Array):
            return None

        def codegen(context: Any, builder: Any, sig: Any, args: Any) -> Any:
            src = context.make_array(sig.args[0])(context, builder, value=args[0])
            out = context.make_array(sig.return_type)(context, builder)
            context.populate_array(
                out,
                data=src.data,
                shape=src.shape,
                strides=src.strides,
                itemsize=src.itemsize,
                meminfo=None,  # no reference count: NRT_incref/decref return at once
            )
            return out._getvalue()

        return a(a), codegen

    @intrinsic
    def _keep(typingctx: Any, a: Any) -> Any:
        def codegen(context: Any, builder: Any, sig: Any, args: Any) -> Any:
            return context.get_dummy_value()  # no code: the use of ``a`` is the point

        return types.none(a), codegen

    @overload(borrowed, inline="always")
    def _borrowed_impl(a: Any) -> Any:
        if not isinstance(a, types.Array):
            return None

        def impl(a: Any) -> Any:
            return _borrow(a)  # type: ignore[call-arg]  # typingctx is numba's

        return impl

    @overload(keep_alive)
    def _keep_alive_impl(a: Any) -> Any:
        def impl(a: Any) -> None:
            _keep(a)  # type: ignore[call-arg]

        return impl


def _resolve(module: str, qualname: str) -> Any:
    return getattr(importlib.import_module(module), qualname)


class Kernel:
    """A kernel: its Python function until the process compiles, then numba's dispatcher.

    Module globals naming a kernel are rebound to the dispatcher when the process
    compiles (:func:`compile_kernels`), so compiled callers call compiled callees
    directly; a kept reference to this object forwards to the dispatcher.
    """

    def __init__(self, func: F, inline: bool) -> None:
        functools.update_wrapper(self, func)
        self.py_func = func
        self.inline = inline
        self._dispatcher: Any = None
        _KERNELS.append(self)

    def dispatcher(self) -> Any:
        """numba's dispatcher of this kernel (created, not compiled, on first use); the
        Python function when numba is unavailable."""
        if self._dispatcher is None:
            compile_one = _numba()
            self._dispatcher = (
                self.py_func if compile_one is None else compile_one(self.py_func, self.inline)
            )
        return self._dispatcher

    @property
    def _cache(self) -> Any:
        """The on-disk cache of the compiled kernel (``None`` when never compiled here)."""
        return None if _POLICY == "off" else getattr(self.dispatcher(), "_cache", None)

    def __call__(self, *args: Any, **kwargs: Any) -> Any:
        global _depth, _spent
        if _compiled:
            return self._dispatcher(*args, **kwargs)
        if _depth or _POLICY == "off":
            return self.py_func(*args, **kwargs)
        if _POLICY == "eager":
            compile_kernels()
            return self._dispatcher(*args, **kwargs)
        _depth = 1
        t0 = time.perf_counter()
        try:
            return self.py_func(*args, **kwargs)
        finally:
            _depth = 0
            _spent += time.perf_counter() - t0
            if _spent > COMPILE_AFTER_SECONDS:
                compile_kernels()

    def __reduce__(self) -> tuple[Any, ...]:
        return _resolve, (self.py_func.__module__, self.py_func.__qualname__)

    def __repr__(self) -> str:
        return f"<kernel {self.py_func.__module__}.{self.py_func.__qualname__}>"


def compile_kernels() -> None:
    """Switch this process to the compiled kernels now (loaded from the on-disk cache,
    compiled where it is stale); a no-op when already done or the policy is ``off``."""
    global _compiled
    if _compiled or _POLICY == "off":
        return
    with _lock:
        if _compiled:
            return
        swap = {id(k): k.dispatcher() for k in _KERNELS}
        for module in list(sys.modules.values()):
            names = getattr(module, "__dict__", None)
            if not isinstance(names, dict):
                continue
            for name, value in list(names.items()):
                if type(value) is Kernel:
                    names[name] = swap[id(value)]
        _compiled = True


def is_compiled() -> bool:
    """Whether this process runs the compiled kernels."""
    return _compiled


@overload
def kernel(func: F) -> F: ...
@overload
def kernel(*, inline: bool = ...) -> Callable[[F], F]: ...


def kernel(func: F | None = None, *, inline: bool = False) -> F | Callable[[F], F]:
    """Compile ``func`` in nopython mode with an on-disk cache, when the process compiles.

    Use as ``@kernel``, or ``@kernel(inline=True)`` to have numba inline the function
    into every compiled caller (for small helpers taking NamedTuples in hot loops).
    """
    if func is None:
        return lambda f: _make(f, inline)
    return _make(func, inline)


def _make(func: F, inline: bool) -> F:
    k = Kernel(func, inline)
    # Defined after the process compiled (a module imported late): the module must
    # bind the dispatcher itself, so that its compiled callers can call it.
    return k.dispatcher() if _compiled else k
