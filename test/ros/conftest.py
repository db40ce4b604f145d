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

"""A fresh OGM mapper fed by the test, one per test: no test sees another's counts or state."""

from __future__ import annotations

from dataclasses import dataclass
import pathlib
from typing import Any, Callable, Iterator

from imgp_mapping.ros.harness import NodeProcess
from nodes_common import Counts, Feeder, OGM_PARAMS, reserved_domain, running, Watcher
import pytest


@dataclass
class Fed:
    """A running mapper, the test's watcher and feeder on its domain."""

    mapper: NodeProcess
    watcher: Watcher
    feeder: Feeder
    counts: Counts
    out: pathlib.Path  # the mapper's output_dir
    domain: int  # its ROS_DOMAIN_ID


@pytest.fixture
def start_fed(tmp_path: pathlib.Path) -> Iterator[Callable[..., Fed]]:
    """
    Return ``start(**params)``: run an OGM mapper with ``params`` over the defaults.

    Its ``output_dir`` is the test's ``tmp_path`` unless ``params`` say otherwise.
    """
    stack: list[Any] = []

    def start(extra_args: tuple[str, ...] = (), feed_scan: str = 'robot1/scan',
              feed_pose: str = 'robot1/pose', **params: Any) -> Fed:
        reservation = reserved_domain()
        domain = reservation.__enter__()
        stack.append(reservation)
        params = {'output_dir': str(tmp_path), **params}
        ctx = running('mapper', {**OGM_PARAMS, **params}, domain_id=domain,
                      extra_args=extra_args)
        mapper = ctx.__enter__()
        stack.append(ctx)
        watcher = Watcher(domain_id=domain)
        stack.append(watcher)
        types = params.get('pose_types', ['PoseStamped'])
        feeder = Feeder(watcher, scan_topic=feed_scan, pose_topic=feed_pose,
                        pose_type=types[0],
                        laser_offset=params.get('laser_offset', (0.0, 0.0, 0.0)))
        feeder.connect()
        return Fed(mapper, watcher, feeder, Counts(watcher), pathlib.Path(params['output_dir']),
                   domain)

    yield start
    while stack:
        item = stack.pop()
        if isinstance(item, Watcher):
            item.close()
        else:
            item.__exit__(None, None, None)


@pytest.fixture
def domain() -> Iterator[int]:
    """Return a ``ROS_DOMAIN_ID`` held for this test alone (see ``reserved_domain``)."""
    with reserved_domain() as held:
        yield held


@pytest.fixture
def fed(start_fed: Callable[..., Fed]) -> Fed:
    """Run an OGM mapper of robot1 on fixed bounds, with the defaults of ``OGM_PARAMS``."""
    return start_fed()
