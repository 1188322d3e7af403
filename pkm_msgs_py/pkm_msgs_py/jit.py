"""The workspace's numba ``njit``, with an on-disk cache that cannot go stale.

numba's cache of a compiled function is checked against that function's own source file
only. The plant's integration kernel inlines functions from other files (the dynamics, the
PD law), so after an edit of one of those, a cached kernel would keep the *old* code. Here
the cache directory is keyed by a hash of every source file that holds compiled kernels,
so any edit compiles afresh (once), and an unchanged workspace starts from the cache.

Import this module before numba is used (every kernel module does: ``from
pkm_msgs_py.jit import njit``). ``NUMBA_CACHE_DIR`` set by the user wins. numba itself is
imported only when a kernel is first called (:class:`Kernel`), so a command that never runs
one (``pkm --help``, ``pkm poles`` with :func:`interpreted`) does not pay for it.
"""

from __future__ import annotations

import contextlib
import functools
import hashlib
import importlib.util
import os
import threading
from pathlib import Path

__all__ = ["njit", "fixed_tuple", "interpreted", "Kernel", "CACHE_DIR", "KERNEL_MODULES",
           "module_cache_subpath"]

# Every module with @njit(cache=True) functions (their sources form the cache key).
KERNEL_MODULES = ("pkm_plant.dynamics", "pkm_plant.integrators", "pkm_plant.closed_loop",
                  "pkm_plant.planar_dynamics", "pkm_plant.planar_stepping", "pkm_plant.planar_loop",
                  "pkm_shaper.planar_modal",
                  "pkm_shaper.planar_prediction", "pkm_controller.pd",
                  "pkm_shaper.modal",
                  "pkm_shaper.prediction", "pkm_msgs_py.control_law",
                  "bringup_scripts.simulation.runner", "pkm_msgs_py.jit")


def _sources_hash() -> str:
    h = hashlib.sha256()
    for name in KERNEL_MODULES:
        try:
            spec = importlib.util.find_spec(name)
        except (ImportError, ValueError):
            spec = None
        if spec is None or not spec.origin or not os.path.exists(spec.origin):
            h.update(f"{name}:missing".encode())
            continue
        h.update(name.encode())
        h.update(Path(spec.origin).read_bytes())
    return h.hexdigest()[:16]


def _cache_dir() -> str:
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return os.path.join(base, "pkm-numba", _sources_hash())


CACHE_DIR = os.environ.setdefault("NUMBA_CACHE_DIR", _cache_dir())
#: NUMBA_DISABLE_JIT=1: every kernel runs as plain Python (numba's own switch, read here so
#: that importing this module does not import numba).
DISABLED = os.environ.get("NUMBA_DISABLE_JIT", "0") not in ("", "0")

_interpreted = threading.local()


def _numba():
    """numba, imported on the first compilation (after NUMBA_CACHE_DIR is set)."""
    import numba

    if getattr(numba.config, "CACHE_DIR", None) != CACHE_DIR:      # numba was imported before us
        numba.config.reload_config()
    _install_locator()
    return numba


@functools.cache
def _install_locator() -> None:
    """Put the workspace's kernels in the cache by module name, not by folder.

    numba files a cached function under a hash of its source folder's absolute path, so a
    second checkout, a ``colcon build`` install tree or a CI clone of the same sources would
    compile every kernel again (over a minute). The cache directory is already keyed by the
    contents of every kernel source (:data:`CACHE_DIR`) and numba checks each entry against a
    hash of its source file's contents, so filing by module name is safe: identical sources
    share their compiled code wherever they are.
    """
    from numba.core import caching

    impl = getattr(caching, "CacheImpl", None) or caching._CacheImpl      # renamed in numba 0.60
    if any(getattr(c, "__name__", "") == "WorkspaceCacheLocator" for c in impl._locator_classes):
        return

    class WorkspaceCacheLocator(caching.UserProvidedCacheLocator):
        def __init__(self, py_func, py_file):
            super().__init__(py_func, py_file)
            module = module_cache_subpath(py_func)
            self._cache_path = os.path.join(caching.config.CACHE_DIR, "modules", module)

        @classmethod
        def from_function(cls, py_func, py_file):
            if module_cache_subpath(py_func) is None:
                return None
            return super().from_function(py_func, py_file)

    impl._locator_classes.insert(0, WorkspaceCacheLocator)


def module_cache_subpath(py_func) -> str | None:
    """The cache folder of a workspace kernel (its module's name), None for any other function."""
    module = getattr(py_func, "__module__", None)
    return module if module in KERNEL_MODULES else None


class Kernel:
    """A function compiled by numba on its first call, not at import.

    Importing a module of kernels costs nothing (numba's import is ~0.3 s, more than a whole
    ``pkm poles``); the first call from Python compiles it (or loads it from the disk cache).
    Inside another kernel it is typed as the numba dispatcher it stands for
    (``_numba_type_``), so kernels call kernels as usual. Within :func:`interpreted` calls run
    the Python function (for a one-off evaluation that would not repay loading the compiler).
    """

    def __init__(self, py_func, options: dict):
        self.py_func = py_func
        self._options = options
        self._dispatcher = None
        functools.update_wrapper(self, py_func)

    @property
    def dispatcher(self):
        if self._dispatcher is None:
            self._dispatcher = _numba().njit(**self._options)(self.py_func)
        return self._dispatcher

    @property
    def _numba_type_(self):
        return self.dispatcher._numba_type_

    def __call__(self, *args, **kwargs):
        if DISABLED or getattr(_interpreted, "on", False):
            return self.py_func(*args, **kwargs)
        return self.dispatcher(*args, **kwargs)

    def __getattr__(self, name):          # signatures, inspect_types, ... of the dispatcher
        # "dispatcher" too: an AttributeError raised while compiling must not come back here
        if name.startswith("__") or name in ("_options", "_dispatcher", "py_func", "dispatcher"):
            raise AttributeError(name)
        return getattr(self.dispatcher, name)

    def __repr__(self) -> str:
        return f"<pkm kernel {self.py_func.__module__}.{self.py_func.__qualname__}>"


@contextlib.contextmanager
def interpreted():
    """Run kernels called in this block (and the kernels they call) as plain Python."""
    before = getattr(_interpreted, "on", False)
    _interpreted.on = True
    try:
        yield
    finally:
        _interpreted.on = before


def njit(*args, **kwargs):
    """numba.njit with ``cache=True`` by default, compiled on first use (:class:`Kernel`)."""
    kwargs.setdefault("cache", True)
    if len(args) == 1 and callable(args[0]):
        return Kernel(args[0], kwargs)
    return lambda fn: Kernel(fn, kwargs)


class _FixedTuple:
    """tuple(array[:n]) for a compile-time n: numba's to_fixed_tuple inside kernels (loaded
    with numba), the plain tuple in Python."""

    @property
    def _numba_type_(self):
        from numba.core.registry import cpu_target
        from numba.np.unsafe.ndarray import to_fixed_tuple

        return cpu_target.typing_context.resolve_value_type(to_fixed_tuple)

    def __call__(self, array, n):
        return tuple(array[:n])


fixed_tuple = _FixedTuple()
