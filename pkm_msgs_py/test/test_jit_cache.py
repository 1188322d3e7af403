"""The kernels' disk cache is filed by module, so two checkouts of the same sources share it."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

from pkm_msgs_py.jit import KERNEL_MODULES, module_cache_subpath

ROOT = Path(__file__).resolve().parents[2]
CALL = ("from pkm_msgs_py.control_law import saturated_pd; "
        "print(saturated_pd(2.0, 0.1, 5.0, 1.0, 0.0, 0.0, 0.0))")


def _checkout(where: Path) -> Path:
    shutil.copytree(ROOT / "pkm_msgs_py" / "pkm_msgs_py", where / "pkm_msgs_py",
                    ignore=shutil.ignore_patterns("__pycache__"))
    return where


def _run(checkout: Path, cache: Path) -> str:
    env = dict(os.environ, PYTHONPATH=str(checkout), NUMBA_CACHE_DIR=str(cache))
    env.pop("NUMBA_DISABLE_JIT", None)
    out = subprocess.run([sys.executable, "-c", CALL], env=env, capture_output=True, text=True,
                         timeout=120, cwd=checkout)
    assert out.returncode == 0, out.stderr
    return out.stdout.strip()


def _files(cache: Path) -> dict[str, float]:
    return {str(p.relative_to(cache)): p.stat().st_mtime for p in cache.rglob("*") if p.is_file()}


def test_a_second_checkout_of_the_same_sources_loads_the_first_ones_compiled_kernels(tmp_path):
    cache = tmp_path / "cache"
    a, b = _checkout(tmp_path / "a"), _checkout(tmp_path / "b")
    first = _run(a, cache)
    written = _files(cache)
    law_cache = os.path.join("modules", "pkm_msgs_py.control_law")
    assert any(name.startswith(law_cache) for name in written), written
    assert _run(b, cache) == first
    assert _files(cache) == written                 # nothing compiled again, nothing rewritten
    # an edit of the source makes numba's own content stamp miss: compiled afresh, not reused
    law = b / "pkm_msgs_py" / "control_law.py"
    law.write_text(law.read_text().replace("tau = kp * (ref - theta)", "tau = 2.0 * kp * (ref - theta)"))
    assert _run(b, cache) != first


def test_only_the_workspace_kernels_are_filed_by_module():
    def kernel():
        pass

    assert module_cache_subpath(kernel) is None
    kernel.__module__ = "pkm_plant.dynamics"
    assert "pkm_plant.dynamics" in KERNEL_MODULES and module_cache_subpath(kernel) == "pkm_plant.dynamics"
