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

"""Named implementations of one interface, chosen by a config option (as rosbags' plugins)."""

from __future__ import annotations

from typing import Callable, Generic, TypeVar

__all__ = ['Registry']

_T = TypeVar('_T')


class Registry(Generic[_T]):
    """
    Implementations by name: a new one is a new module that registers itself.

    Parameters
    ----------
    option
        the config option that names an entry (for the error message).

    """

    def __init__(self, option: str) -> None:
        self.option = option
        self._entries: dict[str, _T] = {}

    def register(self, name: str) -> Callable[[_T], _T]:
        """Return a decorator that registers its argument under ``name``."""
        def add(entry: _T) -> _T:
            self._entries[name] = entry
            return entry
        return add

    def names(self) -> tuple[str, ...]:
        """Return the registered names, sorted."""
        return tuple(sorted(self._entries))

    def __getitem__(self, name: str) -> _T:
        """Return the entry ``name``; an unknown name is an :class:`IMGPError`."""
        entry = self._entries.get(name)
        if entry is None:
            # Imported here: the config imports the gates, which register here.
            from imgp_mapping.models.imgp.config import IMGPError

            msg = f'{self.option} must be one of {self.names()}, got {name!r}'
            raise IMGPError(msg)
        return entry
