"""Child processes that never outlive the `pkm` command that started them."""

from __future__ import annotations

import signal

__all__ = ["die_with_parent"]


def die_with_parent() -> None:
    """``preexec_fn`` of a child (runs between fork and exec): the kernel sends it SIGTERM when
    its parent dies, even of SIGKILL (Linux PR_SET_PDEATHSIG), so a node stops and a recorder
    closes its file instead of running on, orphaned."""
    import ctypes
    ctypes.CDLL(None).prctl(1, signal.SIGTERM)    # 1 = PR_SET_PDEATHSIG
