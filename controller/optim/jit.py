# The numba decorator of every compiled kernel: cached nopython compilation, and its fallback when nothing is writable.
"""``kernel``: ``numba.njit(cache=True)``, nopython mode only, GIL held, and
numpy's float semantics (``error_model="numpy"``: x / 0 is inf or nan, as in
the numpy reference, instead of an exception).

numba caches compiled code next to the module (``__pycache__``), else in
``NUMBA_CACHE_DIR`` or the user's cache directory. When none of them is
writable, ``njit(cache=True)`` raises at decoration time; the kernels then
compile without a cache (every new process compiles again) and one line on
stderr says so. ``nogil`` stays off: a microsecond kernel that releases
the GIL waits a whole switch interval to get it back behind a busy thread.

:func:`warm_up` compiles (or loads from the cache) a set of kernels before
the caller's first timed use, printing "compiling kernels, first run only"
when some of them are not in the cache.
"""

from __future__ import annotations

import sys
import weakref
from typing import Callable

import numba

#: False once a kernel could not be cached (no writable cache location).
caching = True

COMPILING_MESSAGE = "compiling kernels, first run only"
_announced = False  # the message is printed once per process


def kernel(function: Callable | None = None, *, leaf: bool = False) -> Callable:
    """Compile ``function`` with numba in nopython mode, cached on disk when
    possible. ``leaf``: the function allocates nothing (no array, no
    temporary), so it is compiled without numba's reference counting
    (``_nrt=False``): passing arrays between such functions then costs
    nothing, against 20-30 ns of atomic reference counts per call (measured:
    a saturating add 29 ns with them, 0.4 ns without). ``@kernel`` or ``@kernel(leaf=True)``."""
    global caching
    if function is None:
        return lambda inner: kernel(inner, leaf=leaf)
    options = {"error_model": "numpy"}
    if leaf:
        options["_nrt"] = False
    if caching:
        try:
            return numba.njit(cache=True, **options)(function)
        except RuntimeError as error:  # numba: "cannot cache function ...: no locator available"
            caching = False
            print(f"numba: {error}; compiling kernels without a cache", file=sys.stderr)
    return numba.njit(**options)(function)


#: Dispatchers seen compiled in this process: numba's ``signatures`` costs
#: 20 µs a look, more than a warm solve's kernels, and compiled code stays.
_compiled: weakref.WeakSet = weakref.WeakSet()


def is_compiled(dispatcher) -> bool:
    """True when ``dispatcher`` has a compiled signature in this process."""
    if dispatcher in _compiled:
        return True
    if dispatcher.signatures:
        _compiled.add(dispatcher)
        return True
    return False


def in_cache(dispatcher) -> bool:
    """True when numba's on-disk cache holds a version of ``dispatcher`` for
    its current source (numba's index, read as its loader reads it)."""
    cache = getattr(dispatcher, "_cache", None)
    try:
        return bool(cache._cache_file._load_index())
    except (AttributeError, OSError, EOFError):
        return False


def warm_up(calls: list[tuple[Callable, tuple]]) -> None:
    """Call each kernel once with representative arguments (compile or load
    it), announcing on stderr when one must be compiled."""
    global _announced
    pending = [(dispatcher, arguments) for dispatcher, arguments in calls if not is_compiled(dispatcher)]
    if not pending:
        return
    if not _announced and not all(in_cache(dispatcher) for dispatcher, _ in pending):
        print(COMPILING_MESSAGE, file=sys.stderr, flush=True)
        _announced = True
    for dispatcher, arguments in pending:
        dispatcher(*arguments)
