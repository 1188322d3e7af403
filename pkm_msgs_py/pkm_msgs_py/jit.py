"""The workspace's numba ``njit``, with an on-disk cache that cannot go stale.

numba's cache of a compiled function is checked against that function's own source file
only. The plant's integration kernel inlines functions from other files (the dynamics, the
PD law), so after an edit of one of those, a cached kernel would keep the *old* code. Here
the cache directory is keyed by a hash of every source file that holds compiled kernels,
so any edit compiles afresh (once), and an unchanged workspace starts from the cache.

Import this module before numba is used (every kernel module does: ``from
pkm_msgs_py.jit import njit``). ``NUMBA_CACHE_DIR`` set by the user wins.
"""

from __future__ import annotations

import hashlib
import importlib.util
import os
from pathlib import Path

__all__ = ["njit", "fixed_tuple", "CACHE_DIR", "KERNEL_MODULES"]

# Every module with @njit(cache=True) functions (their sources form the cache key).
KERNEL_MODULES = ("pkm_plant.dynamics", "pkm_plant.integrators", "pkm_controller.pd", "pkm_shaper.modal",
                  "pkm_shaper.prediction", "pkm_msgs_py.control_law",
                  "bringup_scripts.runner", "pkm_msgs_py.jit")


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

import numba  # noqa: E402  (after NUMBA_CACHE_DIR is set)

if getattr(numba.config, "CACHE_DIR", None) != CACHE_DIR:      # numba was imported before us
    numba.config.reload_config()


def njit(*args, **kwargs):
    """numba.njit with ``cache=True`` by default."""
    kwargs.setdefault("cache", True)
    return numba.njit(*args, **kwargs)


if numba.config.DISABLE_JIT:
    def fixed_tuple(array, n):
        """tuple(array[:n]) (plain Python when numba is disabled)."""
        return tuple(array[:n])
else:
    from numba.np.unsafe.ndarray import to_fixed_tuple as fixed_tuple  # noqa: F401
