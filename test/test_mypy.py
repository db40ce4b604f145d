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

"""mypy over the package: strict on the mapping core, a plain check on ros/ and experiments/."""

from __future__ import annotations

import pathlib

from mypy import api
import pytest

# The source tree, not an installed copy: the configuration sits beside the package.
ROOT = pathlib.Path(__file__).resolve().parents[1]
CONFIG = ROOT / 'mypy.ini'
PACKAGE = ROOT / 'imgp_mapping'


@pytest.mark.linter
def test_mypy():
    stdout, stderr, status = api.run(['--config-file', str(CONFIG), str(PACKAGE)])
    assert status == 0, f'mypy exited {status}:\n{stdout}{stderr}'
