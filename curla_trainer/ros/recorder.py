"""Record topics of the graph into a rosbag2 MCAP bag from inside a node (the trainer's).

Subscribes with `raw=True`, so the callback gets the CDR bytes as they arrived and they are
written unchanged. Each message is stored with log time = receive time (wall clock) and
publish time = its header stamp (sim time), or for unstamped messages (the episode JSON)
the latest stamp seen, so every message of a bag sits on the sim-time axis.

The trainer calls `start_episode(evaluation)` before it asks the sim for a reset: the
camera frames of that episode are then kept by `curla_trainer.bag.policy.keep_message`.
"""

import time
from collections.abc import Sequence

from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

from curla_sim.ros.common import lean_subscription
from curla_trainer.bag.cdr import leading_stamp_ns, leads_with_stamp
from curla_trainer.bag.policy import RecordingConfig, keep_message
from curla_trainer.bag.writer import BagWriter, QosSpec


def type_name_of(msg_type) -> str:
    """'sensor_msgs/msg/Image' for the rclpy class `sensor_msgs.msg.Image`."""
    return f'{msg_type.__module__.split(".")[0]}/msg/{msg_type.__name__}'


def qos_spec(qos: QoSProfile) -> QosSpec:
    """The ROS-free description of an rclpy QoS profile, for metadata.yaml."""
    return QosSpec(
        reliability='best_effort' if qos.reliability == ReliabilityPolicy.BEST_EFFORT
        else 'reliable',
        durability='transient_local' if qos.durability == DurabilityPolicy.TRANSIENT_LOCAL
        else 'volatile',
        history='keep_all' if qos.history == HistoryPolicy.KEEP_ALL else 'keep_last',
        depth=int(qos.depth),
    )


def qos_profile(spec: QosSpec) -> QoSProfile:
    """The rclpy QoS profile for a recorded QosSpec (what `curla bag play` offers)."""
    return QoSProfile(
        reliability=ReliabilityPolicy.BEST_EFFORT if spec.reliability == 'best_effort'
        else ReliabilityPolicy.RELIABLE,
        durability=DurabilityPolicy.TRANSIENT_LOCAL if spec.durability == 'transient_local'
        else DurabilityPolicy.VOLATILE,
        history=HistoryPolicy.KEEP_ALL if spec.history == 'keep_all'
        else HistoryPolicy.KEEP_LAST,
        depth=max(1, int(spec.depth)),
    )


class BagRecorder:
    """Subscribe to `topics` on `node` and write what arrives into `directory`."""

    SUBSCRIPTION_DEPTH = 200
    """Queue depth of the recorder's subscriptions (metadata keeps the topic's own QoS)."""

    def __init__(self, node: Node, directory, topics: Sequence[tuple[str, type, QoSProfile]],
                 config: RecordingConfig | None = None, continue_bag: bool = False):
        self.node = node
        self.config = config = config or RecordingConfig()
        self.writer = BagWriter(directory, chunk_size=config.chunk_size,
                                flush_every_s=config.flush_every_s, continue_bag=continue_bag)
        self.evaluation = False
        self.latest_stamp_ns = 0
        self.received: dict[str, int] = {}
        """Messages received per topic since the start (recorded or not)."""
        self._frames: dict[str, int] = {}
        self._subscriptions = []
        for topic, msg_type, qos in topics:
            type_name = type_name_of(msg_type)
            self.writer.add_topic(topic, type_name, [qos_spec(qos)])
            stamped = leads_with_stamp(type_name)
            # the topic's policies, a deeper queue: the trainer's callbacks (reset,
            # checkpoint) can hold the executor for a while and nothing may be dropped
            listen = QoSProfile(reliability=qos.reliability, durability=qos.durability,
                                history=HistoryPolicy.KEEP_LAST,
                                depth=max(int(qos.depth), self.SUBSCRIPTION_DEPTH))
            self._subscriptions.append(lean_subscription(
                node, msg_type, topic, self._callback(topic, stamped), listen, raw=True))

    def _callback(self, topic: str, stamped: bool):
        def on_message(data: bytes) -> None:
            self.record(topic, data, stamped)

        return on_message

    def start_episode(self, evaluation: bool) -> None:
        """Start counting camera frames for a new episode of the given kind."""
        self.evaluation = bool(evaluation)
        self._frames.clear()

    def record(self, topic: str, data: bytes, stamped: bool) -> None:
        """Write one received message if the recording policy keeps it."""
        receive_ns = time.time_ns()
        self.received[topic] = self.received.get(topic, 0) + 1
        if stamped:
            self.latest_stamp_ns = leading_stamp_ns(data)
        frame = self._frames.get(topic, 0)
        self._frames[topic] = frame + 1
        if keep_message(self.config, topic, self.evaluation, frame):
            self.writer.write(topic, data, receive_ns, self.latest_stamp_ns)

    def close(self) -> None:
        """Stop subscribing and finalize the bag (summary + metadata.yaml)."""
        for sub in self._subscriptions:
            self.node.destroy_subscription(sub)
        self._subscriptions.clear()
        self.writer.close()
