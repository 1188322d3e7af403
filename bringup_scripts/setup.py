import os
from glob import glob

from setuptools import find_packages, setup

package_name = 'bringup_scripts'

setup(
    name=package_name,
    version='0.1.0',
    packages=find_packages(exclude=['test', 'test.*']),
    # Launch files ship inside the Python package too, so the pip-installed CLI finds them.
    package_data={package_name: ['launch/*.launch.py']},
    data_files=[
        ('share/ament_index/resource_index/packages',
            ['resource/' + package_name]),
        ('share/' + package_name, ['package.xml']),
        (os.path.join('share', package_name, 'launch'),
            glob(os.path.join(package_name, 'launch', '*.launch.py'))),
        (os.path.join('share', package_name, 'urdf'), glob('urdf/*.urdf')),
        (os.path.join('share', package_name, 'foxglove'), glob('foxglove/*.json')),
    ],
    python_requires='>=3.10',
    # Runtime Python dependencies with lower bounds. The ROS 2 client libraries and message
    # packages (rclpy, sensor_msgs, ...) and the sibling workspace packages are deliberately
    # not listed here: on a ROS 2 install they come from apt/colcon, not from pip (see
    # package.xml); in a virtual environment `make venv` installs them (requirements-ros.txt
    # and the five packages together).
    install_requires=[
        'numpy>=1.26',
        'scipy>=1.11',
        'pyyaml>=6',
        'matplotlib>=3.8',
        'mcap>=1.1',
        'mcap-ros2-support>=0.5',
        # The campaign engine (bringup_scripts.studies.engine): a LocalCluster or an existing
        # scheduler; imported only when a campaign or study runs.
        'dask[distributed]>=2024.8',
        'tqdm>=4.66',
        # `pkm view` / `pkm up --foxglove`: the Foxglove SDK's WebSocket server (imported only then).
        'foxglove-sdk>=0.30',
    ],
    zip_safe=True,
    maintainer='PKM maintainers',
    maintainer_email='pkm-maintainers@example.com',
    description='Launch files, parameter files and the pkm CLI of the planar five-bar simulation.',
    license='Apache-2.0',
    extras_require={'test': ['pytest']},
    entry_points={
        'console_scripts': [
            'pkm = bringup_scripts.cli:main',
        ],
    },
)
