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
The log readers by name, and :func:`open_log`, which picks one by the file.

Modelled on rosbags' ``AnyReader`` and its ``STORAGE_PLUGINS``: each format is a
:class:`LogFormat` (a name, the file suffixes it claims, a sniffer of the first lines, a
reader returning a :class:`~imgp_mapping.files.logs.base.ScanLog`) in :data:`FORMATS`. A new
format is one new module and one entry here.

"""

from __future__ import annotations

from dataclasses import dataclass
import os
from typing import Any, Callable, Mapping

from imgp_mapping.files.logs import carmen, rosbag
from imgp_mapping.files.logs.base import LogError, ScanLog

__all__ = ['FORMATS', 'LogFormat', 'detect_format', 'open_log']


@dataclass(frozen=True)
class LogFormat:
    """
    One log format.

    Attributes
    ----------
    name
        the format's name, the key of its reader options.
    suffixes
        file-name endings that pick the format without reading the file.
    sniff
        ``sniff(path) -> bool``: the file's first lines are in this format.
    read
        ``read(path, **options) -> ScanLog``.

    """

    name: str
    suffixes: tuple[str, ...]
    sniff: Callable[[str], bool]
    read: Callable[..., ScanLog]


FORMATS: dict[str, LogFormat] = {
    'carmen': LogFormat('carmen', carmen.SUFFIXES, carmen.sniff, carmen.read_carmen),
    'rosbag2': LogFormat('rosbag2', rosbag.SUFFIXES, rosbag.sniff, rosbag.read_bag),
}


def detect_format(path: str | os.PathLike[str]) -> str:
    """Return the name of the format of ``path``: by its suffix, else by sniffing it."""
    name = os.fspath(path)
    for fmt in FORMATS.values():
        if name.endswith(fmt.suffixes):
            return fmt.name
    for fmt in FORMATS.values():
        if fmt.sniff(name):
            return fmt.name
    msg = f'cannot tell the format of {name!r} (known: {sorted(FORMATS)})'
    raise LogError(msg)


def open_log(path: str | os.PathLike[str], *, log_format: str | None = None,
             options: Mapping[str, Mapping[str, Any]] | None = None) -> ScanLog:
    """
    Read a scan log with the reader of its format.

    Parameters
    ----------
    path
        the log file.
    log_format
        a name in :data:`FORMATS`; None: :func:`detect_format`.
    options
        reader options by format name, e.g. ``{'carmen': {'convention': 'closed'}}``; the
        options of formats other than the file's are ignored, so a caller need not know it.

    """
    if not os.path.exists(path):
        msg = f'no such log file or bag: {os.fspath(path)!r}'
        raise LogError(msg)
    name = detect_format(path) if log_format is None else log_format
    if name not in FORMATS:
        msg = f'format must be one of {sorted(FORMATS)}, got {name!r}'
        raise LogError(msg)
    return FORMATS[name].read(path, **dict((options or {}).get(name, {})))
