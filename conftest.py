"""Session-wide test settings for the whole workspace (see pytest.ini).

Keeps ROS 2 traffic of tests that start nodes on this machine: DDS discovery on localhost
only, and a ROS domain of this test run's own so that two runs at once (a developer's and a
CI run, or two terminals) don't see each other's topics. Both are defaults: a value already
in the environment wins. Processes that tests start inherit them.
"""

import os

os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
# One BLAS thread, as `pkm` runs (bringup_scripts.cli.single_threaded_blas) and as Dask's workers
# do, so that in-process and cluster results are the same to the last bit.
for _var in ('OPENBLAS_NUM_THREADS', 'OMP_NUM_THREADS', 'MKL_NUM_THREADS'):
    os.environ.setdefault(_var, '1')
# Domain ids 1..100: inside the range every RMW accepts, 0 (everyone's default) left out.
os.environ.setdefault('ROS_DOMAIN_ID', str(1 + os.getpid() % 100))

# ---------------------------------------------------------------------------- serial tests
#: Test files that run alone in `make test`'s second pass (the first runs the rest on two
#: workers): everything in tests/ but PARALLEL_FILES (node graphs and processes), the
#: `ros`-marked tests, and these files of the package tests, which start nodes or processes and
#: measure timing or signals (a busy neighbour would make them slow or flaky).
SERIAL_FILES = frozenset({
    "test_logs_replay_schedule.py", "test_process_session.py", "test_bag_signals.py",
    "test_recorder_disk_full.py", "test_recorder_core.py", "test_shaper_params.py",
})


#: The files of tests/ that start no node and time nothing (the MuJoCo references, the import
#: structure, message conversion, the colcon build): they run in the first pass.
PARALLEL_FILES = frozenset({
    "test_mujoco_crosscheck.py", "test_planar_mujoco_reference.py", "test_structure.py",
    "test_graph_convert.py", "test_colcon_layout.py",
})


def pytest_collection_modifyitems(config, items):
    import pytest

    for item in items:
        path = item.path
        if ((path.parent.name == "tests" and path.name not in PARALLEL_FILES) or path.name in SERIAL_FILES
                or item.get_closest_marker("ros") is not None):
            item.add_marker(pytest.mark.serial)
