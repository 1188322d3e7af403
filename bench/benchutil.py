"""What the benchmark scripts share: the workspace on sys.path and the --json output."""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("pkm_msgs_py", "pkm_plant", "pkm_controller", "pkm_shaper", "bringup_scripts")


def use_workspace() -> None:
    """Put the workspace's packages first on sys.path (a script run without the venv's install)."""
    for pkg in PACKAGES:
        if str(ROOT / pkg) not in sys.path:
            sys.path.insert(0, str(ROOT / pkg))


def write_json(target: str | None, doc: Any, indent: int = 2) -> None:
    """The --json option: nothing for None, stdout for '-', else the file."""
    if not target:
        return
    text = json.dumps(doc, indent=indent)
    if target == "-":
        print(text)
    else:
        Path(target).write_text(text + "\n")
