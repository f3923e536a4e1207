"""The recorder's core: received CDR bytes -> the bag, camera frames kept by episode kind.

Pure Python (no rclpy): the recorder node (`curla_trainer.ros.recorder_node`) hands every
message it receives to `Recording.record` as the bytes that arrived. Each message is stored
with log time = receive time (wall clock) and publish time = its header stamp (sim time),
or for unstamped messages (the episode JSON) the latest stamp seen, so every message of a
bag sits on the sim-time axis.

Which camera frames are kept depends on the episode they belong to (every frame of an
evaluation episode, every Nth of a training one: `curla_trainer.bag.policy`). The recorder
is a process of its own, so nothing tells it "the next episode is an evaluation" in step
with the frames: a message from the trainer and the sim's frames come over different
writers, and DDS orders nothing across writers. Instead each frame is decided by the
`/vehicle/status` of its own stamp. The sim publishes the frame and the status of step k
with the same header stamp, and the status carries the sim's own `eval` flag (the
`evaluation` parameter the trainer set before it asked for the reset, applied by the
reset itself) and the step index within the episode. So the decision needs no ordering
at all: a frame whose status is already here is decided at once; a frame that arrives
first is held until that status comes (the sim publishes it right after the frame), and
written then, before the status, with its own receive time. A frame whose status cannot
come any more (a later status came first, or the bag closes) is kept: only a status can
say a frame may go.

With several rollout workers (the bag of `curla train --workers N`) every worker's frames
are judged by that worker's own status (/w1/camera/image_raw by /w1/vehicle/status): a
FrameGate per worker, since the workers' sims keep their own sim time and may stamp the
same instant. An unstamped message gets the latest stamp seen on any topic.
"""

import struct
import time
from collections import OrderedDict
from collections.abc import Sequence
from typing import NamedTuple

from curla_sim.ros import topics
from curla_trainer.bag.cdr import joint_state_values, leading_stamp_ns, leads_with_stamp
from curla_trainer.bag.policy import RecordingConfig, keep_message
from curla_trainer.bag.writer import BagWriter, QosSpec


class Received(NamedTuple):
    """One message as it arrived."""

    topic: str
    data: bytes
    receive_ns: int
    """Wall clock at arrival (the MCAP log time)."""
    stamp_ns: int
    """Its header stamp, or the latest stamp seen for an unstamped message."""


class FrameGate:
    """Decide camera frames by the status of their stamp (module docstring); ROS-free.

    One worker's: its frames and its statuses only (`Recording` keeps one per worker).

    `status()` and `frame()` return the frames to write now, in arrival order.
    """

    MEMORY = 256
    """Statuses remembered (their stamp's kind and step) for frames that come after them."""
    MAX_HELD = 256
    """Frames held at most; past that the oldest is kept without waiting for its status."""

    def __init__(self, config: RecordingConfig):
        self.config = config
        self._kinds: OrderedDict[int, tuple[bool, int]] = OrderedDict()
        self._held: list[Received] = []
        self._newest_status_ns = -1

    def status(self, stamp_ns: int, evaluation: bool, step: int) -> list[Received]:
        """A status arrived: remember its kind and step; release the frames it decides."""
        self._kinds[stamp_ns] = (bool(evaluation), int(step))
        self._kinds.move_to_end(stamp_ns)
        while len(self._kinds) > self.MEMORY:
            self._kinds.popitem(last=False)
        self._newest_status_ns = max(self._newest_status_ns, stamp_ns)
        out, still = [], []
        for held in self._held:
            if held.stamp_ns == stamp_ns:
                if self._keep(held.topic, evaluation, step):
                    out.append(held)
            elif held.stamp_ns < stamp_ns:
                out.append(held)  # its own status went past: keep it
            else:
                still.append(held)
        self._held = still
        return out

    def frame(self, msg: Received) -> list[Received]:
        """A camera frame arrived: [msg] to keep it now, [] to drop or hold it."""
        kind = self._kinds.get(msg.stamp_ns)
        if kind is not None:
            return [msg] if self._keep(msg.topic, *kind) else []
        if msg.stamp_ns < self._newest_status_ns:
            return [msg]  # no status of its stamp is coming any more
        self._held.append(msg)
        if len(self._held) > self.MAX_HELD:
            return [self._held.pop(0)]
        return []

    def flush(self) -> list[Received]:
        """The frames still held (the bag is closing): all kept."""
        out, self._held = self._held, []
        return out

    def _keep(self, topic: str, evaluation: bool, step: int) -> bool:
        return keep_message(self.config, topic, evaluation, step)


class Recording:
    """One bag being recorded: `record` each received message, `close` at the end."""

    def __init__(self, directory, topic_table: Sequence[tuple[str, str, Sequence[QosSpec]]],
                 config: RecordingConfig | None = None, continue_bag: bool = False):
        """`topic_table`: (topic, type name such as 'sensor_msgs/msg/Image', offered QoS)."""
        self.config = config = config or RecordingConfig()
        self.writer = BagWriter(directory, chunk_size=config.chunk_size,
                                flush_every_s=config.flush_every_s, continue_bag=continue_bag)
        self.gates: dict[int, FrameGate] = {0: FrameGate(config)}
        """Each worker's FrameGate (worker 0's the only one with one worker)."""
        self.latest_stamp_ns = 0
        self.received: dict[str, int] = {}
        """Messages received per topic since the start (recorded or not)."""
        self._stamped: dict[str, bool] = {}
        self._routes: dict[str, tuple[int, str]] = {}
        """topic -> (its worker, its per-worker name): whose gate and status it is."""
        self._closed = False
        for topic, type_name, qos in topic_table:
            self.writer.add_topic(topic, type_name, list(qos))
            self._stamped[topic] = leads_with_stamp(type_name)
            worker, name = topics.worker_topic(topic)
            self._routes[topic] = worker or 0, name  # a run's topic goes by worker 0's gate
            self.gates.setdefault(worker or 0, FrameGate(config))

    @property
    def gate(self) -> FrameGate:
        """Worker 0's FrameGate (the only one with one worker)."""
        return self.gates[0]

    @property
    def total_received(self) -> int:
        """Messages received so far, all topics."""
        return sum(self.received.values())

    def record(self, topic: str, data: bytes, receive_ns: int | None = None) -> None:
        """Write one received message of a topic in the table, by the recording policy."""
        receive_ns = time.time_ns() if receive_ns is None else int(receive_ns)
        self.received[topic] = self.received.get(topic, 0) + 1
        if not self.config.enabled:
            return
        if self._stamped[topic]:
            self.latest_stamp_ns = leading_stamp_ns(data)
        msg = Received(topic, data, receive_ns, self.latest_stamp_ns)
        worker, name = self._routes[topic]
        if name in self.config.camera_topics:
            self._write(self.gates[worker].frame(msg))
            return
        if name == topics.STATUS:
            self._write(self.gates[worker].status(msg.stamp_ns, *_kind_and_step(data)))
        self._write([msg])

    def _write(self, messages: Sequence[Received]) -> None:
        for m in messages:
            self.writer.write(m.topic, m.data, m.receive_ns, m.stamp_ns)

    def close(self) -> None:
        """Write the frames still held, then finalize the bag (summary + metadata.yaml)."""
        if not self._closed:
            for gate in self.gates.values():
                self._write(gate.flush())
            self._closed = True
        self.writer.close()


def _kind_and_step(status: bytes) -> tuple[bool, int]:
    """(evaluation, step) of a serialized /vehicle/status.

    A malformed one counts as step 0 of an evaluation: its frame is kept.
    """
    try:
        _, values = joint_state_values(status)
        return values.get('eval', 1.0) >= 0.5, int(values.get('step', 0))
    except (struct.error, ValueError, IndexError, UnicodeDecodeError, OverflowError):
        return True, 0
