"""Record topics of the graph into a rosbag2 MCAP bag: the rclpy side of `Recording`.

Subscribes with `raw=True`, so the callback gets the CDR bytes as they arrived, and hands
them to `curla_trainer.bag.recording.Recording`, which writes them unchanged and decides
which camera frames to keep (from the status of each frame's own stamp). The recorder node
(`curla_trainer.ros.recorder_node`) is the one user; it runs in a process of its own.
"""

from collections.abc import Sequence

from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

from curla_sim.ros.common import lean_subscription
from curla_trainer.bag.policy import RecordingConfig
from curla_trainer.bag.recording import Recording
from curla_trainer.bag.writer import QosSpec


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
    """Subscribe to `topics` on `node` and record what arrives into `directory`."""

    SUBSCRIPTION_DEPTH = 200
    """Queue depth of the recorder's subscriptions (metadata keeps the topic's own QoS)."""

    def __init__(self, node: Node, directory, topics: Sequence[tuple[str, type, QoSProfile]],
                 config: RecordingConfig | None = None, continue_bag: bool = False,
                 last: Sequence[str] = ()):
        """Subscribe to every topic but those in `last` (see `subscribe_last`).

        A reader of a `last` topic then says the others have matched their publishers.
        """
        self.node = node
        self.recording = Recording(
            directory, [(topic, type_name_of(msg_type), [qos_spec(qos)])
                        for topic, msg_type, qos in topics], config, continue_bag)
        self._subscriptions = []
        self._last = [entry for entry in topics if entry[0] in last]
        for entry in topics:
            if entry[0] not in last:
                self._subscribe(*entry)

    def _subscribe(self, topic: str, msg_type, qos: QoSProfile) -> None:
        # the topic's policies, a deeper queue: while the recorder's process is
        # descheduled (it shares a CPU) or writes a chunk, nothing may be dropped
        listen = QoSProfile(reliability=qos.reliability, durability=qos.durability,
                            history=HistoryPolicy.KEEP_LAST,
                            depth=max(int(qos.depth), self.SUBSCRIPTION_DEPTH))
        self._subscriptions.append(lean_subscription(
            self.node, msg_type, topic, self._callback(topic), listen, raw=True))

    def unmatched(self) -> list[str]:
        """The subscribed topics none of whose publishers has matched this recorder yet."""
        return [sub.topic_name for sub in self._subscriptions if sub.get_publisher_count() < 1]

    def subscribe_last(self) -> list[str]:
        """Subscribe the `last` topics now (once); returns them."""
        last, self._last = self._last, []
        for entry in last:
            self._subscribe(*entry)
        return [entry[0] for entry in last]

    def _callback(self, topic: str):
        record = self.recording.record

        def on_message(data: bytes) -> None:
            record(topic, data)

        return on_message

    @property
    def writer(self):
        """The bag's BagWriter."""
        return self.recording.writer

    @property
    def received(self) -> dict[str, int]:
        """Messages received per topic since the start (recorded or not)."""
        return self.recording.received

    def close(self) -> None:
        """Stop subscribing and finalize the bag (summary + metadata.yaml)."""
        for sub in self._subscriptions:
            self.node.destroy_subscription(sub)
        self._subscriptions.clear()
        self.recording.close()
