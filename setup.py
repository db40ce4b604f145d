# Copyright 2026 The imgp_mapping Authors
#
# Licensed under the Apache License, Version 2.0 (the "License");
# you may not use this file except in compliance with the License.
# You may obtain a copy of the License at
#
#     http://www.apache.org/licenses/LICENSE-2.0
#
# Unless required by applicable law or agreed to in writing, software
# distributed under the License is distributed on an "AS IS" BASIS,
# WITHOUT WARRANTIES OR CONDITIONS OF ANY KIND, either express or implied.
# See the License for the specific language governing permissions and
# limitations under the License.

"""Build script for the imgp_mapping ament_python package."""

from glob import glob

from setuptools import find_packages, setup

package_name = 'imgp_mapping'

setup(
    name=package_name,
    version='0.1.0',
    packages=find_packages(exclude=['test']),
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + package_name]),
        ('share/' + package_name, ['package.xml']),
        ('share/' + package_name + '/config', glob('config/*.yaml')),
        ('share/' + package_name + '/launch', glob('launch/*.launch.py')),
    ],
    install_requires=['setuptools', 'numpy', 'scipy', 'matplotlib', 'PyYAML', 'threadpoolctl'],
    # bags: map-bag and log-to-bag (rosbag2 sqlite3 and MCAP without a ROS install)
    extras_require={'test': ['pytest', 'scikit-learn', 'flake8', 'pydocstyle'],
                    'bags': ['rosbags'],
                    # view: the Foxglove live view (foxglove_port) and map-log --mcap
                    'view': ['foxglove-sdk', 'rosbags']},
    zip_safe=True,
    maintainer='imgp_mapping maintainers',
    maintainer_email='maintainers@imgp-mapping.invalid',
    description='Occupancy maps with an infinite mixture of Gaussian-process experts.',
    license='Apache-2.0',
    entry_points={
        'console_scripts': [
            'mapper = imgp_mapping.ros.mapper:main',
            'simulator = imgp_mapping.ros.simulator:main',
        ],
    },
)
