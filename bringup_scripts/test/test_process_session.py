"""The set-up pkm record and pkm replay share (graph.process_session.ProcessSession): a stop
signal only notes the request, the context is their own, the previous handlers come back."""

from __future__ import annotations

import os
import signal

from bringup_scripts.graph.process_session import ProcessSession


def test_a_stop_signal_is_noted_and_calls_on_stop_and_the_old_handlers_come_back():
    before = {s: signal.getsignal(s) for s in ProcessSession.SIGNALS}
    called: list[int] = []
    session = ProcessSession(on_stop=lambda: called.append(1))
    try:
        assert session.stopped_by is None
        os.kill(os.getpid(), signal.SIGTERM)           # would end the test process without it
        os.kill(os.getpid(), signal.SIGINT)            # would raise KeyboardInterrupt
        assert session.requests == [signal.SIGTERM, signal.SIGINT] and called == [1, 1]
        assert session.stopped_by == "SIGTERM"
    finally:
        session.restore()
    assert {s: signal.getsignal(s) for s in ProcessSession.SIGNALS} == before
    session.restore()                                   # idempotent


def test_its_context_is_its_own_and_is_shut_down_with_the_nodes():
    import rclpy

    session = ProcessSession()
    try:
        ctx = session.ros_context()
        node = rclpy.create_node("process_session_test", context=ctx, start_parameter_services=False)
        assert ctx.ok() and not rclpy.ok()            # not the global context
        session.shut_down(node, None)
        assert not ctx.ok()
        session.shut_down()                             # idempotent
    finally:
        session.restore()
