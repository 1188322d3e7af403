"""The planner's choices as plain names, importable without scipy or numba (the CLI builds its
options from them before it knows whether it will simulate anything).

``FAMILIES`` is the shaper table's keys (pkm_shaper.shapers.SHAPERS) after ``none``;
pkm_shaper/test/test_shapers.py checks that the two agree.
"""

DESIGNS = ("initial", "mean", "final", "scheduled", "swept", "refined")
MODE_SETS = ("low", "high", "all")
FAMILIES = ("none", "zv", "zvd", "zvdd", "mzv", "ei", "ei2", "ei3", "si")
