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
The session's map models, built from a :class:`~imgp_mapping.online.session.SessionConfig`.

They are the pipeline's adapters (:mod:`imgp_mapping.models.adapters`), as offline.

``'imgp'`` is OM_IMGP with the session's mixture settings, ``'ogm'`` the log-odds grid (its
variance is the Bernoulli variance ``p (1 - p)`` of observed cells and
:data:`UNOBSERVED_VARIANCE` elsewhere). Each model is imported when its backend is made, so a
session of one kind never loads the other.

"""

from __future__ import annotations

from typing import TYPE_CHECKING

from imgp_mapping.models.adapters import make_model
from imgp_mapping.models.base import MapModel, UNOBSERVED_VARIANCE
import numpy as np

if TYPE_CHECKING:  # pragma: no cover
    from imgp_mapping.models.imgp.config import IMGPConfig
    from imgp_mapping.online.session import SessionConfig  # the session builds backends

__all__ = ['UNOBSERVED_VARIANCE', 'imgp_config', 'make_backend']


def imgp_config(config: SessionConfig) -> IMGPConfig:
    """Return the mixture's config with the session's settings."""
    # Imported late: the 'ogm' backend does not need it.
    from imgp_mapping.models.imgp.config import IMGPConfig

    # The session's model groups, as the offline loop carries map-log's; how later batches
    # join is the online session's own (map-log's mixture takes one batch).
    return IMGPConfig.from_options(config, join=config.online.join)


def make_backend(config: SessionConfig, rng: np.random.Generator) -> MapModel:
    """Return the map model ``config.backend`` names, drawing its randomness from ``rng``."""
    if config.backend == 'imgp':
        return make_model('imgp', imgp_config(config), rng=rng)
    return make_model('ogm', rng=rng)
