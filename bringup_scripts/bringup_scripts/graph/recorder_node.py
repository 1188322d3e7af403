"""The recorder node: an rclpy shell around recording.recorder_core.RecorderCore, run by
graph/recorder_process.py. Raw subscriptions (CDR bytes to the core's queue, receive time in ns;
with ``message_info`` the middleware's receive and source stamps); table topics subscribed at
once with the table's QoS, others when discovered with a QoS matching every publisher, like
``ros2 bag record``; the core's ``recorder/ack`` every 10 joint_states and 0.1 s."""

from __future__ import annotations

import os
import time

from diagnostic_msgs.msg import KeyValue
from rclpy.clock import Clock, ClockType
from rclpy.event_handler import SubscriptionEventCallbacks
from rclpy.node import Node

from bringup_scripts.graph.recorder_ros import diagnostics_callback, subscription_qos
from bringup_scripts.recording.msgdefs import BagError, message_class
from bringup_scripts.recording.recorder_core import RecorderCore, resolve_name
from pkm_msgs_py import topics as tp

__all__ = ["RecorderNode"]


class RecorderNode(Node):
    """Raw subscriptions to what the core wants; each message goes to the core's queue with its
    receive time; ack, losses and discovery on steady timers. ``close()`` finishes the bag."""

    def __init__(self, writer, *, namespace="/pkm", topics=None, all_topics=False, clock=False,
                 message_info=False, context=None, name=None, log_failure=True, planar=False):
        super().__init__(name or f"pkm_recorder_{os.getpid()}", context=context,
                         start_parameter_services=False)
        self.core = RecorderCore(writer, namespace, topics, all_topics, self._log, log_failure, clock,
                                 planar=planar)
        self.writer, self.message_info, self.namespace, self.discoveries = writer, message_info, namespace, 0
        self.subs: dict[str, object] = {}
        self.resubscribe: set[str] = set()
        for topic, spec in self.core.wanted.items():
            if spec is not None:
                self._subscribe(topic, spec[0], spec[1], offered=None)
        steady = Clock(clock_type=ClockType.STEADY_TIME)
        self.pub_ack = None
        if self.core.js_topic in self.core.wanted:
            ack_topic = resolve_name(tp.RECORDER_ACK, namespace)
            self.pub_ack = self.create_publisher(KeyValue, ack_topic, tp.ACK_QOS)
            self.ack_timer = self.create_timer(0.1, self._heartbeat, clock=steady)
        self.timer = self.create_timer(0.2, self.discover, clock=steady)
        self.loss_timer = self.create_timer(1.0, self.core.store_losses, clock=steady)
        self.discover()

    failure = property(lambda self: self.core.failure)

    def _log(self, level: str, text: str) -> None:
        """The core's log lines (``dropped`` ones at most once a second)."""
        if level == "error":
            self.get_logger().error(text)
        elif level == "dropped":
            self.get_logger().warn(text, throttle_duration_sec=1.0)
        else:
            self.get_logger().warn(text)

    def _ack(self) -> None:
        value = self.core.ack() if self.pub_ack is not None else None
        if value is not None:
            self.pub_ack.publish(KeyValue(key=self.get_fully_qualified_name(), value=value))

    def _heartbeat(self) -> None:
        def matched(topics):
            return [t for t in topics if t in self.subs and self.subs[t].get_publisher_count()]
        self.core.matched = matched(self.core.loop_topics)
        self.core.goals_matched = matched(self.core.goal_topics)
        self._ack()

    def _subscribe(self, topic: str, type_name: str, hint, offered) -> None:
        try:
            cls = message_class(type_name)
            self.writer.add_topic(topic, type_name, offered if offered else hint)
        except (BagError, ImportError, AttributeError, ValueError) as exc:
            self.core.warn_once(topic, f"not recording {topic} ({type_name}): {exc}")
            return
        # No message_lost callback: with the EventsExecutor it deadlocks rmw_fastrtps in Jazzy
        # (take_event vs on_sample_lost lock-order inversion, ros2/rmw_fastrtps#890).
        events = SubscriptionEventCallbacks(incompatible_qos=lambda ev, t=topic: self._incompatible(t))
        qos = subscription_qos(offered or [], hint, topic in self.core.keep_all)
        self.subs[topic] = self.create_subscription(cls, topic, self._callback(topic), qos, raw=True,
                                                    event_callbacks=events)

    def _incompatible(self, topic: str) -> None:
        if topic not in self.resubscribe:
            self.get_logger().warn(f"{topic}: a publisher's QoS is incompatible with the table's; "
                                   "subscribing again with a QoS that matches every publisher")
            self.resubscribe.add(topic)

    def _callback(self, topic: str):
        put, now_ns, ack = self.core.put, time.time_ns, self._ack
        if topic == self.core.diagnostics:         # the global /diagnostics: this namespace's statuses
            return diagnostics_callback(self.core, topic, self.namespace)
        if self.message_info:
            def on_message_info(data, info) -> None:
                received = info.get("received_timestamp") or now_ns()
                if put(topic, data, int(received), int(info.get("source_timestamp") or received)):
                    ack()
            return on_message_info

        def on_message(data) -> None:
            if put(topic, data, now_ns()):
                ack()
        return on_message

    def discover(self) -> None:
        """Subscribe to wanted topics that appeared; re-subscribe after a QoS mismatch; note stream
        topics with several publishers."""
        if self.writer.finished:
            return
        self.discoveries += 1
        if self.discoveries % 5 == 1:         # once a second: graph queries on the executor's thread
            for topic in self.core.gaps.keys() & self.subs.keys():
                self.core.note_publishers(topic, [resolve_name(i.node_name, i.node_namespace)
                                                  for i in self.get_publishers_info_by_topic(topic)])
        for topic, types in self.get_topic_names_and_types():
            if (topic in self.subs and topic not in self.resubscribe) or not self.core.records(topic):
                continue
            infos = self.get_publishers_info_by_topic(topic)
            if not infos:
                continue
            spec = self.core.wanted.get(topic)
            type_name = spec[0] if spec else types[0]
            if len(types) > 1:
                self.core.warn_once(topic, f"{topic} has several types {types}; recording {type_name}")
            offered = [i.qos_profile for i in infos if i.topic_type == type_name]
            if topic in self.resubscribe:
                self.resubscribe.discard(topic)
                self.destroy_subscription(self.subs.pop(topic))
                self._subscribe(topic, type_name, None, offered)
            else:
                self._subscribe(topic, type_name, spec[1] if spec else None, offered)

    def close(self) -> dict[str, int]:
        """Finish the recording (idempotent): say goodbye to the plant, write what is queued,
        store the losses, finish the bag; the messages written per topic."""
        self.timer.cancel()
        self.loss_timer.cancel()
        if self.pub_ack is not None and not self.ack_timer.is_canceled():   # a failed one says it too
            self.ack_timer.cancel()
            self.pub_ack.publish(KeyValue(key=self.get_fully_qualified_name(), value="bye"))
        return self.core.close()

