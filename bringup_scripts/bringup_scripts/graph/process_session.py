"""What ``pkm record`` and ``pkm replay`` set up alike around their loop
(graph.recorder_process.record, graph.replay_process.replay): SIGINT and SIGTERM that only note
the request (a handler never raises inside a write or a publish), an rclpy context of their own
without rclpy's signal handlers, and at the end the nodes destroyed, the context shut down and
the previous handlers back."""

from __future__ import annotations

import signal
from collections.abc import Callable

__all__ = ["ProcessSession"]


class ProcessSession:
    """Installs the stop handlers when made; ``on_stop`` is called on each request (e.g. to stop
    a player at once). :meth:`ros_context` makes the context, :meth:`shut_down` ends it,
    :meth:`restore` puts the previous handlers back (both idempotent)."""

    SIGNALS = (signal.SIGINT, signal.SIGTERM)

    def __init__(self, on_stop: Callable[[], None] | None = None):
        self.requests: list[int] = []
        self.on_stop = on_stop
        self.context = None
        self._previous = {s: signal.signal(s, self._request) for s in self.SIGNALS}

    def _request(self, signum, frame) -> None:
        self.requests.append(signum)
        if self.on_stop is not None:
            self.on_stop()

    @property
    def stopped_by(self) -> str | None:
        """The name of the first signal that asked to stop (SIGINT, SIGTERM), None if none did."""
        return signal.Signals(self.requests[0]).name if self.requests else None

    def ros_context(self):
        """A new rclpy Context, initialised without rclpy's own signal handlers."""
        import rclpy
        from rclpy.context import Context
        from rclpy.signals import SignalHandlerOptions

        self.context = Context()
        rclpy.init(context=self.context, signal_handler_options=SignalHandlerOptions.NO)
        return self.context

    def shut_down(self, *nodes) -> None:
        """Destroy ``nodes`` (None: one not made) and shut the context down."""
        for node in nodes:
            if node is not None:
                node.destroy_node()
        if self.context is not None:
            self.context.try_shutdown()

    def restore(self) -> None:
        """The signal handlers as they were before."""
        for s, old in self._previous.items():
            signal.signal(s, old)
