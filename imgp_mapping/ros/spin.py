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

from contextlib import contextmanager
import os
import signal
import sys
import threading
from types import FrameType
from typing import Any, Callable, Iterator, Sequence

import rclpy
from rclpy.exceptions import ParameterException
from rclpy.executors import (Executor, ExternalShutdownException, MultiThreadedExecutor,
                             SingleThreadedExecutor)
from rclpy.node import Node
from rclpy.signals import SignalHandlerOptions

__all__ = ['spin_node']


#: How long [s] the executor waits for work before it looks whether a stop was asked for.
POLL = 0.1

_STOPS = (signal.SIGINT, signal.SIGTERM)


@contextmanager
def _stop_on_signals() -> Iterator[Callable[[], bool]]:
    """
    Turn the first SIGINT or SIGTERM into a request to stop; yield what tells it was made.

    ``rclpy``'s own handlers (turned off in :func:`_spin`) shut the context down from a
    thread of theirs whenever the signal comes, and call Python's handler, which raises
    ``KeyboardInterrupt`` wherever the main thread is: half-way through a callback, or inside
    the constructor of an executor's task, whose finalizer then prints a traceback at exit.
    Here the first signal only asks: the callback in progress finishes, the spin loop sees
    the request and the node closes while the context still works. A second signal (a
    callback that does not end) raises ``KeyboardInterrupt`` as Python's handler would.
    Off the main thread, where Python cannot take signals, nothing is installed.
    """
    requests = 0

    def on_signal(signum: int, frame: FrameType | None) -> Any:
        nonlocal requests
        requests += 1
        if requests > 1:
            raise KeyboardInterrupt

    if threading.current_thread() is not threading.main_thread():
        yield lambda: False
        return
    previous = {s: signal.signal(s, on_signal) for s in _STOPS}
    try:
        yield lambda: requests > 0
    finally:
        for s, handler in previous.items():
            signal.signal(s, handler)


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

    The first Ctrl-C (SIGINT) or SIGTERM lets the callback in progress finish, ends the spin
    within :data:`POLL` and closes the node before ``rclpy`` shuts down; a second one
    interrupts whatever runs.

    A node may have a ``close()``, called at shutdown before it is destroyed; when it returns
    False (a thread of its own could not be stopped in time), the process ends with
    ``os._exit`` once everything is shut down.

    Returns
    -------
    code
        0 after a clean shutdown, 2 after a configuration error.

    """
    with _stop_on_signals() as stop_requested:
        code, abandoned = _spin(stop_requested, factory, name=name, argv=argv,
                                config_errors=config_errors, error_prefix=error_prefix,
                                threads=threads)
    if abandoned:
        # A thread is still in the middle of its work (a node's close() said so): the
        # interpreter's finalization would stop it wherever it is, and one stopped inside
        # rclpy's C++ aborts the process. Everything is closed: end here.
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(code)
    return code


def _spin(stop_requested: Callable[[], bool], factory: Callable[[], Node], *, name: str,
          argv: Sequence[str] | None,
          config_errors: tuple[type[BaseException], ...], error_prefix: str,
          threads: int) -> tuple[int, bool]:
    """Run :func:`spin_node`'s node and return its exit code and whether it was abandoned."""
    rclpy.init(args=[sys.argv[0], *(sys.argv[1:] if argv is None else argv)],
               signal_handler_options=SignalHandlerOptions.NO)
    node = None
    code = 0
    abandoned = False
    try:
        node = factory()
        executor: Executor = (MultiThreadedExecutor(num_threads=threads) if threads > 1
                              else SingleThreadedExecutor())
        executor.add_node(node)
        try:
            while rclpy.ok() and not stop_requested():
                executor.spin_once(timeout_sec=POLL)
        finally:
            executor.shutdown()
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except RuntimeError:
        # A shutdown from outside (another thread, a callback) may come under the executor,
        # which then fails to take a message it was already taking: not an error.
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
    return code, abandoned
