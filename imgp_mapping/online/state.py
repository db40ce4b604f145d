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
Whole-state save and resume of a :class:`~imgp_mapping.online.session.MappingSession`.

One file holds everything the session knows (issue 16): the beams buffered and integrated,
the mixture (observations, indicators, experts and their hyperparameters, the gate), the
grid, the tiles' sample windows or the median, the counters, the random generator's state and
the configuration it was built with. :func:`write_state` writes it atomically (a temporary
file beside it, fsync, rename), so that a crash while writing leaves the previous file intact;
:func:`read_state` refuses, with a message that says what differs, a file of another format,
one written with a configuration that cannot be continued, or a corrupt or truncated one.

The file: a magic line, a JSON header line (format, package version, the configuration's
option values, the payload's length and SHA-256), then the payload, the session's state as a
pickle. The checksum is checked before anything is unpickled, so a damaged file is refused
without being interpreted. Read only state files you wrote: a pickle can run code.

Options that only pace the steps or say when to stop iterating (:data:`PACE_OPTIONS`) may
differ on resume; the new values apply (``map-log --resume --iterations 8`` of a node's
checkpoint). Any other difference is refused: the saved mixture was built with the old values.

"""

from __future__ import annotations

import hashlib
import json
import math
import os
import pathlib
import pickle
from typing import Any, TYPE_CHECKING

from imgp_mapping import __version__
from imgp_mapping.options import option_values

if TYPE_CHECKING:  # pragma: no cover
    from imgp_mapping.online.session import MappingSession, SessionConfig

__all__ = ['FORMAT', 'PACE_OPTIONS', 'StateError', 'read_state', 'write_state']

#: the file format written; files of another format are refused
FORMAT = 1
MAGIC = b'imgp_mapping session state\n'
#: options that may differ between the saved session and the resumed one
PACE_OPTIONS = frozenset({'iteration_period', 'publish_period', 'integration_delay',
                          'max_iterations', 'tolerance', 'min_samples'})


class StateError(ValueError):
    """A state file that cannot be read or continued (the reason says why)."""


def _jsonable(values: dict[str, Any]) -> dict[str, Any]:
    """Return option values as JSON reads them back (tuples as lists, inf spelt out)."""
    def one(v: Any) -> Any:
        if isinstance(v, (tuple, list)):
            return [one(x) for x in v]
        if isinstance(v, float) and not math.isfinite(v):
            return repr(v)
        return v

    return {k: one(v) for k, v in values.items()}


def write_state(path: os.PathLike[str] | str, session: MappingSession, *,
                timeout: float | None = None) -> int:
    """
    Write the whole state of ``session`` to ``path``, atomically; return the bytes written.

    Safe to call from any thread: the state is taken between two steps, waiting at most
    ``timeout`` [s] for the step in progress (``TimeoutError`` after it; None: no limit).
    """
    payload = session.dump_state(timeout)
    header = {'format': FORMAT, 'package': __version__,
              'config': _jsonable(option_values(session.config)),
              'payload_bytes': len(payload), 'sha256': hashlib.sha256(payload).hexdigest()}
    head = MAGIC + json.dumps(header, sort_keys=True).encode() + b'\n'
    path = pathlib.Path(path)
    tmp = path.with_name(f'.{path.name}.{os.getpid()}.tmp')
    try:
        with open(tmp, 'wb') as f:
            f.write(head)
            f.write(payload)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    finally:
        if tmp.exists():
            tmp.unlink()
    try:  # the rename itself, on the folder
        fd = os.open(path.parent, os.O_RDONLY)
    except OSError:
        pass
    else:
        try:
            os.fsync(fd)
        finally:
            os.close(fd)
    return len(head) + len(payload)


def read_state(path: os.PathLike[str] | str, config: SessionConfig) -> MappingSession:
    """
    Return the session saved in ``path``, continued with ``config``.

    Raises
    ------
    StateError
        for a file that is not a state file, of another format, damaged or truncated, or
        saved with options (other than :data:`PACE_OPTIONS`) that differ from ``config``'s.
    OSError
        when the file cannot be read.

    """
    from imgp_mapping.online.session import MappingSession

    path = pathlib.Path(path)
    with open(path, 'rb') as f:
        magic = f.read(len(MAGIC))
        if magic != MAGIC:
            msg = f'{path} is not an imgp_mapping state file'
            raise StateError(msg)
        line = f.readline(1 << 20)
        try:
            header = json.loads(line)
        except ValueError:
            msg = f'{path}: its header is damaged'
            raise StateError(msg) from None
        if not isinstance(header, dict) or header.get('format') != FORMAT:
            got = header.get('format') if isinstance(header, dict) else None
            msg = f'{path} has state format {got!r}; this version reads format {FORMAT}'
            raise StateError(msg)
        payload = f.read()
    if len(payload) != header.get('payload_bytes') or \
            hashlib.sha256(payload).hexdigest() != header.get('sha256'):
        msg = f'{path} is truncated or damaged: {len(payload)} bytes of state, the header ' \
              f"says {header.get('payload_bytes')!r} (or the checksum differs)"
        raise StateError(msg)
    saved = header.get('config', {})
    now = _jsonable(option_values(config))
    differ = sorted(k for k in set(saved) | set(now)
                    if k not in PACE_OPTIONS and saved.get(k) != now.get(k))
    if differ:
        what = '; '.join(f'{k}: saved {saved.get(k)!r}, now {now.get(k)!r}' for k in differ)
        msg = f'{path} was saved with other settings, which the mixture was built with: {what}'
        raise StateError(msg)
    try:
        state = pickle.loads(payload)
    except Exception as e:  # noqa: B902 -- a checked payload that still fails
        msg = f'{path}: the state cannot be read back ({type(e).__name__}: {e})'
        raise StateError(msg) from None
    return MappingSession.from_state(state, config)
