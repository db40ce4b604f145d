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

"""The mapping core never imports rclpy or message packages."""

import pathlib
import subprocess
import sys

import imgp_mapping

PACKAGE = pathlib.Path(imgp_mapping.__file__).parent
ROS_MODULES = ('rclpy', 'rosidl', 'sensor_msgs', 'nav_msgs', 'geometry_msgs', 'std_msgs',
               'std_srvs', 'builtin_interfaces', 'rcl_interfaces')


def core_modules():
    names = []
    for path in sorted(PACKAGE.rglob('*.py')):
        rel = path.relative_to(PACKAGE.parent).with_suffix('')
        if {'ros', 'experiments'} & set(rel.parts) or rel.name in ('__main__', 'cli'):
            continue
        names.append('.'.join(rel.parts).removesuffix('.__init__'))
    return names


def test_core_modules_found():
    names = core_modules()
    assert 'imgp_mapping.geometry.grid' in names and 'imgp_mapping.geometry.observations' in names


def test_core_never_imports_ros():
    """Import every core module in a fresh interpreter and list what got loaded."""
    code = (
        'import importlib, sys\n'
        f'for name in {core_modules()!r}:\n'
        '    importlib.import_module(name)\n'
        f'bad = sorted(m for m in sys.modules if m.split(".")[0] in {ROS_MODULES!r})\n'
        'print(",".join(bad))\n'
    )
    out = subprocess.run([sys.executable, '-c', code], capture_output=True, text=True,
                         check=True, cwd=str(PACKAGE.parent))
    assert out.stdout.strip() == '', f'core imported ROS modules: {out.stdout.strip()}'


def test_cli_help_lists_commands():
    out = subprocess.run([sys.executable, '-m', 'imgp_mapping', '--help'],
                         capture_output=True, text=True, check=True, cwd=str(PACKAGE.parent))
    for command in ('reproduce', 'map-log', 'bench', 'mapper', 'simulator', 'demo'):
        assert command in out.stdout
