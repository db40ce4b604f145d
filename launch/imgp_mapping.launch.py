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

"""
Launch the simulator and the mapper with ``config/*.yaml`` (full ROS 2 installs only).

``ros2 launch imgp_mapping imgp_mapping.launch.py [backend:=ogm] [simulate:=false]
[log_path:=/path/to/intel.gfs.log.gz] [time_scale:=10.0] [params_file:=/path/to/params.yaml]``;
``params_file`` defaults to the ``config/paper.yaml`` profile (the paper's scenario), and
``config/real_laser.yaml`` holds the settings measured on real logs. View ``map`` and
``map_variance`` in RViz with a Map display, durability Transient Local.
"""

import os

from ament_index_python.packages import get_package_share_directory
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument
from launch.conditions import IfCondition
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node


def generate_launch_description():
    share = get_package_share_directory('imgp_mapping')
    backend = LaunchConfiguration('backend')
    log_path = LaunchConfiguration('log_path')
    time_scale = LaunchConfiguration('time_scale')
    params_file = LaunchConfiguration('params_file')
    return LaunchDescription([
        DeclareLaunchArgument('backend', default_value='imgp',
                              description="mapper backend: 'imgp' or 'ogm'"),
        DeclareLaunchArgument('simulate', default_value='true',
                              description='start the scan simulator'),
        DeclareLaunchArgument('log_path', default_value='',
                              description='CARMEN log for the simulator (empty: two robots)'),
        DeclareLaunchArgument('time_scale', default_value='0.0',
                              description='pace the log this many times faster than real time '
                                          '(0: the rate of config/simulator.yaml)'),
        DeclareLaunchArgument('params_file',
                              default_value=os.path.join(share, 'config', 'paper.yaml'),
                              description='mapper profile (config/real_laser.yaml: '
                                          'settings for a real laser)'),
        Node(package='imgp_mapping', executable='simulator', name='simulator', output='screen',
             condition=IfCondition(LaunchConfiguration('simulate')),
             parameters=[os.path.join(share, 'config', 'simulator.yaml'),
                         {'log_path': log_path, 'time_scale': time_scale}]),
        Node(package='imgp_mapping', executable='mapper', name='mapper', output='screen',
             parameters=[params_file, {'backend': backend}]),
    ])
