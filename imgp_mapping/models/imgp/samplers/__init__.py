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
Samplers of the indicators (Alg. 1, line 6), chosen by name (``IMGPConfig.sampler``).

:mod:`.base` is the interface and the registry; :mod:`.gibbs` the paper's Gibbs sampler,
:mod:`.metropolis` its Metropolised form, :mod:`.parallel` batches of simultaneous
Metropolis-Hastings steps with the proposals of :mod:`.proposals`. Importing this package
registers all three.

"""

from imgp_mapping.models.imgp.samplers import gibbs, metropolis, parallel
from imgp_mapping.models.imgp.samplers.base import make_sampler, Sampler, SAMPLERS

__all__ = ['gibbs', 'make_sampler', 'metropolis', 'parallel', 'Sampler', 'SAMPLERS']
