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
Two saved maps side by side at one scale, each with its free-space texture in the title.

For the demo's map before and after a change (issue 17, point 4): each FOLDER is a ``demo
--out`` folder (its ``map.npz`` and ``report.json``, whose ``scores.free_space`` the demo
wrote). From the repository root:

    PYTHONPATH=. python3 tools/before_after.py FOLDER_A "title A" FOLDER_B "title B" OUT.png

"""

import json
import pathlib
import sys

from imgp_mapping.experiments.plotting import save_figure
from imgp_mapping.files.maps import load_arrays


def main(argv: list[str]) -> int:
    """Draw the two maps; return the exit code."""
    if len(argv) != 5:
        sys.stderr.write(__doc__ or '')
        return 2
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(12.0, 5.2))
    FigureCanvasAgg(fig)
    for i, (folder, title) in enumerate(((argv[0], argv[1]), (argv[2], argv[3]))):
        path = pathlib.Path(folder)
        grid, prob, _ = load_arrays(path / 'map.npz')
        scores = json.loads((path / 'report.json').read_text()).get('scores', {})
        free = scores.get('free_space', {})
        ax = fig.add_subplot(1, 2, i + 1)
        im = ax.imshow(prob, origin='lower', extent=grid.extent, cmap='gray_r', vmin=0.0,
                       vmax=1.0, interpolation='nearest')
        ax.set_aspect('equal')
        ax.set_title(f"{title}\nAUC {scores.get('auc_probability', float('nan')):.4f}, "
                     f"{free.get('speckles', '-')} speckles, roughness "
                     f"{free.get('roughness', float('nan')):.4f}", fontsize=9)
        ax.set_xlabel('x [m]', fontsize=8)
        ax.set_ylabel('y [m]', fontsize=8)
        fig.colorbar(im, ax=ax, shrink=0.8, label='p(occupied)')
    save_figure(fig, argv[4], dpi=90)
    return 0


if __name__ == '__main__':
    sys.exit(main(sys.argv[1:]))
