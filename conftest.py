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
