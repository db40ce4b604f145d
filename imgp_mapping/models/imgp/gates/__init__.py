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
Dirichlet-process gates (Eqs. 15-16): the field gate and the graph gate.

:mod:`.base` is the interface the mixture uses and the registry by name; :mod:`.graph` and
:mod:`.field` hold the two structures (:mod:`.lattice` the field's lattice reads), and
:mod:`.graph_backend` and :mod:`.field_backend` put them behind the interface. Importing this
package registers both.

"""

from imgp_mapping.models.imgp.gates import field_backend, graph_backend
from imgp_mapping.models.imgp.gates.base import Gate, GATES, make_gate

__all__ = ['field_backend', 'Gate', 'GATES', 'graph_backend', 'make_gate']
