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

"""The standard ``main()`` of a node: init, spin until Ctrl-C, clean up, exit code."""

from __future__ import annotations

import os
import sys
from typing import Callable, Sequence

import rclpy
from rclpy.exceptions import ParameterException
from rclpy.executors import ExternalShutdownException, MultiThreadedExecutor
from rclpy.node import Node

__all__ = ['spin_node']


def spin_node(factory: Callable[[], Node], *, name: str, argv: Sequence[str] | None,
              config_errors: tuple[type[BaseException], ...] = (ValueError,),
              error_prefix: str = '', threads: int = 1) -> int:
    """
    Run a node until Ctrl-C or shutdown and return the process exit code.

    Parameters
    ----------
    factory
        builds the node once ``rclpy`` is initialised.
    name
        the executable's name, shown before a configuration error.
    argv
        command-line arguments after the program name (``--ros-args ...`` pass through);
        ``None`` reads ``sys.argv``.
    config_errors
        exceptions that mean the node was configured wrongly: printed with their reason,
        exit code 2, no traceback.
    error_prefix
        text between ``name:`` and the reason of a configuration error.
    threads
        executor threads: more than 1 lets callbacks in their own callback group (a service
        that waits) run beside the others.

    A node may have a ``close()``, called at shutdown before it is destroyed; when it returns
    False (a thread of its own could not be stopped in time), the process ends with
    ``os._exit`` once everything is shut down.

    Returns
    -------
    code
        0 after a clean shutdown, 2 after a configuration error.

    """
    rclpy.init(args=[sys.argv[0], *(sys.argv[1:] if argv is None else argv)])
    node = None
    code = 0
    abandoned = False
    try:
        node = factory()
        if threads > 1:
            executor = MultiThreadedExecutor(num_threads=threads)
            executor.add_node(node)
            executor.spin()
        else:
            rclpy.spin(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except RuntimeError:
        # Ctrl-C shuts the context down under the executor, which may then fail to take a
        # message it was already taking: that is the shutdown, not an error.
        if rclpy.ok():
            raise
    except config_errors + (ParameterException,) as e:
        print(f'{name}: {error_prefix}{e}', file=sys.stderr)
        code = 2
    finally:
        if node is not None:
            close = getattr(node, 'close', None)
            if close is not None:
                abandoned = close() is False
            node.destroy_node()
        rclpy.try_shutdown()
    if abandoned:
        # A thread is still in the middle of its work (a node's close() said so): the
        # interpreter's finalization would stop it wherever it is, and one stopped inside
        # rclpy's C++ aborts the process. Everything is closed: end here.
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(code)
    return code
