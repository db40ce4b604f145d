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

"""Helpers shared by the offline commands."""

from __future__ import annotations

import os
import pathlib
import sys

__all__ = ['refuse_output_folder']


def refuse_output_folder(command: str, path: pathlib.Path) -> bool:
    """
    Create the output folder ``path`` if needed; say on stderr why it cannot be written.

    The commands call this before they compute anything, so that an unwritable ``--out``
    does not throw away a finished map or benchmark.

    Returns
    -------
    refused
        True (after writing ``<command>: <reason>`` to stderr) if the folder is unusable.

    """
    problem = None
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        problem = f'cannot create the output folder {os.fspath(path)!r}: {err.strerror or err}'
    else:
        if not os.access(path, os.W_OK | os.X_OK):
            problem = f'the output folder {os.fspath(path)!r} is not writable'
    if problem:
        sys.stderr.write(f'{command}: {problem}\n')
    return problem is not None
