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
Poses in the plane, ``(x [m], y [m], yaw [rad])``: composition, inverse, a quaternion's yaw.

The mapping is 2-D, so a transform (a bag's tf, a pose message, the laser's mount on the base)
is taken as its projection on the plane: its x and y, and its rotation about z.
"""

from __future__ import annotations

import math

__all__ = ['Pose2', 'compose', 'inverse', 'yaw_of']

Pose2 = tuple[float, float, float]


def compose(a: Pose2, b: Pose2) -> Pose2:
    """Return ``a * b``: pose ``b`` given in the frame of pose ``a``, in ``a``'s parent."""
    c, s = math.cos(a[2]), math.sin(a[2])
    return (a[0] + c * b[0] - s * b[1], a[1] + s * b[0] + c * b[1],
            math.remainder(a[2] + b[2], 2 * math.pi))


def inverse(a: Pose2) -> Pose2:
    """Return the inverse of pose ``a``."""
    c, s = math.cos(a[2]), math.sin(a[2])
    return (-c * a[0] - s * a[1], s * a[0] - c * a[1], -a[2])


def yaw_of(x: float, y: float, z: float, w: float) -> float:
    """Return the rotation about z of a unit quaternion (its projection on the plane)."""
    return math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
