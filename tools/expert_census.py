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
How many experts overlap where the robot is, along a replayed stream (issue 14, point 3).

Runs ``stream`` with the arguments given after EVERY (for instance ``LOG --params-file P
--log-step 1 --heldout-seed 0 --quiet --out DIR``) and, after every EVERY-th step, prints
one JSON line: the step, the training set's observations, units and experts, the experts'
median size, and at the points of a 0.25 m lattice within 2 m of the last scan's pose the
mean number of experts whose gate field reaches the point (``pt_any``: weight above 1e-3)
and whose weight is above :func:`~imgp_mapping.models.imgp.prediction.mixture_floor`
(``mixture_threshold`` times the point's largest; ``pt_mixed``: the experts the
``'mixture'`` prediction asks there), and the experts that
reach any of those points (``disk_experts``). A local step's prediction and sweep cost
follow ``pt_mixed`` and ``disk_experts``. Usage, from the repository root:

    PYTHONPATH=. python3 tools/expert_census.py EVERY LOG [stream options]

"""

import json
import sys

from imgp_mapping.experiments import stream as st
from imgp_mapping.models.imgp.prediction import mixture_floor
from imgp_mapping.online.session import MappingSession
import numpy as np

RADIUS = 2.0  # [m] around the last pose
SPACING = 0.25  # [m] between the census points


def census(session: MappingSession, pose: np.ndarray, step: int) -> dict:
    """Return the census of the session's mixture around ``pose`` (see the module)."""
    model = session._backend.model
    book = model.book
    sizes = np.array([m.shape[0] for m in book.members.values()])
    g = np.arange(-RADIUS, RADIUS + 1e-9, SPACING)
    pts = np.stack(np.meshgrid(g + pose[0], g + pose[1]), -1).reshape(-1, 2)
    pts = pts[np.hypot(pts[:, 0] - pose[0], pts[:, 1] - pose[1]) <= RADIUS]
    parts = list(model.gating.mixing_weights(pts, book))
    floor = mixture_floor(model, parts, len(pts))
    reach = np.zeros(len(pts))
    mixed = np.zeros(len(pts))
    for _, rows, w in parts:
        reach[rows] += w > 1e-3
        mixed[rows] += w > floor[rows]  # as predict_mixed keeps them
    return {'step': step, 'observations': int(len(book.obs)), 'units': book.n_units,
            'experts': int(sizes.size), 'expert_size_p50': float(np.median(sizes)),
            'pt_any': round(float(reach.mean()), 2), 'pt_mixed': round(float(mixed.mean()), 2),
            'disk_experts': len({k for k, _, _ in parts})}


def main(argv: list[str]) -> int:
    every = int(argv[0])
    real_step, real_add = MappingSession.step, MappingSession.add_scan
    pose = [np.zeros(2)]
    count = [0]

    def add_scan(self: MappingSession, p, *a, **kw):  # noqa: ANN202
        pose[0] = np.asarray(p, dtype=float)[:2]
        return real_add(self, p, *a, **kw)

    def step(self: MappingSession, **kw):  # noqa: ANN202
        out = real_step(self, **kw)
        count[0] += 1
        backend = self._backend
        if count[0] % every == 0 and backend is not None and hasattr(backend, 'model'):
            print(json.dumps(census(self, pose[0], count[0])), flush=True)
        return out

    MappingSession.step = step  # type: ignore[method-assign]
    MappingSession.add_scan = add_scan  # type: ignore[method-assign]
    return st.main(argv[1:])


if __name__ == '__main__':
    sys.exit(main(sys.argv[1:]))
