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
Files only where allowed: names the node writes are confined to one folder.

The mapper writes under its ``output_dir`` only (issue 16): a name given over the graph
(``map_save_path``) is relative to it, and :func:`inside` refuses one that would leave it, by
an absolute path, a ``..`` or a symbolic link that points out.

"""

from __future__ import annotations

import os
import pathlib

__all__ = ['PathError', 'inside']


class PathError(ValueError):
    """A file name that would leave the folder it must stay in."""


def inside(root: os.PathLike[str] | str, name: os.PathLike[str] | str) -> pathlib.Path:
    """
    Return ``root / name``, refusing a name that would leave ``root``.

    Parameters
    ----------
    root
        the folder (need not exist yet).
    name
        a relative path; its folders and the file itself may exist, and may be symbolic
        links as long as they resolve inside ``root``.

    Raises
    ------
    PathError
        for an empty or absolute name, a ``..`` part, or a resolved path outside ``root``.

    """
    rel = pathlib.PurePath(name)
    if not str(name) or rel.is_absolute() or rel.anchor:
        msg = f'{str(name)!r} must be a relative path (under {str(root)!r})'
        raise PathError(msg)
    if '..' in rel.parts:
        msg = f"{str(name)!r} must not contain '..'"
        raise PathError(msg)
    base = pathlib.Path(root)
    path = base / rel
    real_base = base.resolve()
    real = path.resolve()  # follows the links that exist; the rest is kept as given
    if real != real_base and real_base not in real.parents:
        msg = f'{str(name)!r} leaves {str(root)!r} (it resolves to {str(real)!r})'
        raise PathError(msg)
    return path
