"""A CLI call pays only for what it uses: `pkm --help` and `pkm poles` load neither numba nor
scipy (numba alone is ~0.3 s of start-up); a simulation still compiles its kernels."""

import json
import subprocess
import sys

import pytest

PROBE = """
import json, sys
from bringup_scripts.cli import main
try:
    code = main(sys.argv[1:])
except SystemExit as e:
    code = e.code
print(json.dumps({"code": code, "heavy": sorted(m for m in ("numba", "scipy", "rclpy", "matplotlib")
                                                if m in sys.modules)}), file=sys.stderr)
"""


def _probe(*argv):
    out = subprocess.run([sys.executable, "-c", PROBE, *argv], capture_output=True, text=True, timeout=120)
    return json.loads(out.stderr.strip().splitlines()[-1]), out.stdout


@pytest.mark.parametrize("argv", [("--help",), ("poles", "0.6", "1.15"), ("poles", "0.6", "1.15", "--json"),
                                  ("poles", "0.01", "0", "5", "--preset", "3rrr", "--json"),
                                  ("poles", "--help")])
def test_light_commands_import_no_compiler_and_no_scipy(argv):
    doc, _ = _probe(*argv)
    assert doc["code"] in (0, None)
    assert doc["heavy"] == []


def test_poles_as_python_equal_the_compiled_kernels():
    from pkm_msgs_py.jit import interpreted
    from pkm_msgs_py.robot import load_preset
    from pkm_shaper.modal import modes_at_point

    robot = load_preset("paper")
    for point in ((0.6, 1.15), (0.2, 0.6), (0.5, 0.5)):
        _, compiled = modes_at_point(robot, point)
        with interpreted():
            _, python = modes_at_point(robot, point)
        for a, b in zip(compiled, python):
            assert abs(a.pole - b.pole) <= 1e-12 * abs(a.pole)


def test_a_simulation_runs_the_compiled_kernels():
    doc, out = _probe("simulate", "--start", "0.6,1.15", "--goal", "0.7,1.15", "--duration", "0.2",
                      "--integrator", "rk4", "--dt", "1e-3", "--json")
    assert doc["code"] in (0, None)
    assert "numba" in doc["heavy"]
    assert json.loads(out)["final"]["t"] == pytest.approx(0.2)
