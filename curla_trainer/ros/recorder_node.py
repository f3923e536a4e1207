"""The recorder node: writes the run's bag from a process of its own, off the lockstep path.

rosbag2's design: the recorder is one more reader of the graph's topics, so recording costs
the lockstep nodes nothing but one more delivery per message (in-process, its executor
wake-ups for the ten or so recorded messages a step would be the trainer's, and the trainer
is on the lockstep path). Those wake-ups still take CPU the lockstep nodes share: on
rclpy's SingleThreadedExecutor two thirds of the recorder's CPU went to the executor's
own Python (rebuilding its wait set for every message), so it spins the EventsExecutor,
which serves no services here and the recorder has none (bench/README.md, "The recorder's
executor"). A thin node around `curla_trainer.ros.recorder.BagRecorder`;
which camera frames are kept is decided by `curla_trainer.bag.recording` from the status of
each frame's own stamp, so the recorder needs no word from the trainer about the episode.
With several rollout workers (`workers`) it records every worker's topics, under /w<k>,
and each worker's frames go by that worker's status; the trainer's episode summaries and
the agent's metrics are the run's, recorded once.

Stopping: SIGINT or SIGTERM (the launcher's stop, or the kernel's when the launcher dies)
does not end the node at once. It takes what is still queued (until nothing arrived for
QUIET_S, `drain_s` at most), then finalizes the bag (summary + metadata.yaml). On a normal
finish the trainer has already waited until the recorder acknowledged its last reward and
summary, so the bag holds the run up to its last episode summary. `curla train` starts
this node when the run has a bag (`curla_trainer.launch.graph_processes`).
"""

import time
from dataclasses import dataclass

import rclpy
from nav_msgs.msg import Odometry
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node
from rclpy.qos import QoSProfile
from rclpy.signals import SignalHandlerOptions
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import CameraInfo, Image, JointState
from std_msgs.msg import String

from curla_sim.ros import topics
from curla_sim.ros.common import (
    LATCHED_QOS,
    LOCKSTEP_QOS,
    exit_logger,
    exit_with_launcher,
    make_executor,
    seconds_problem,
    spin_until,
)
from curla_sim.ros.params import declare_config
from curla_trainer.bag.policy import RecordingConfig, recorded_topic_names
from curla_trainer.errors import ConfigError
from curla_trainer.ros.recorder import BagRecorder


@dataclass(frozen=True)
class RecorderParams:
    """The recorder node's parameters (`curla train` fills bag_dir from the trainer's)."""

    bag_dir: str = ''
    """The bag directory to write ('' = record nothing: the node exits)."""
    camera_every_train: int = RecordingConfig.camera_every_train
    """Keep every Nth camera frame of a training episode (0 = none)."""
    camera_every_eval: int = RecordingConfig.camera_every_eval
    """Keep every Nth camera frame of an evaluation episode (0 = none)."""
    record_chase: bool = False
    """Also record the sim's chase-camera view."""
    bag_continue: bool = False
    """Add a new file to the bag in bag_dir instead of starting a new bag."""
    drain_s: float = 2.0
    """On a stop signal, take queued messages for at most this long before closing."""
    workers: int = 1
    """The run's rollout workers: each one's topics are recorded (under /w<k> with several;
    `curla train` sets it from the trainer's `workers`)."""


def recorded_topics(record_chase: bool, workers: int = 1) -> list[tuple[str, type, QoSProfile]]:
    """(topic, message class, the QoS its publisher offers) of everything the bag holds.

    The topics are `policy.recorded_topic_names`: with several workers every worker's
    under its namespace, and the run's episode summaries and agent metrics once.
    """
    q = LOCKSTEP_QOS
    kinds = {
        topics.CLOCK: (Clock, q), topics.IMAGE: (Image, q), topics.CAMERA_INFO: (CameraInfo, q),
        topics.ODOM: (Odometry, q), topics.STATUS: (JointState, q),
        topics.COLLISION: (JointState, q), topics.LATENT: (Image, q),
        topics.CONTROL: (JointState, q), topics.REWARD: (JointState, q),
        topics.EPISODE: (String, LATCHED_QOS),
        topics.AGENT_METRICS: (JointState, QoSProfile(depth=10)),
        topics.CHASE_IMAGE: (Image, q),
    }
    return [(name, *kinds[topics.worker_topic(name)[1]])
            for name in recorded_topic_names(record_chase, workers)]


class RecorderNode(Node):
    """Records the graph's topics into bag_dir; see the module docstring."""

    QUIET_S = 0.1
    """Draining ends once nothing arrived for this long."""

    def __init__(self, **kwargs):
        # No parameter services: the node spins the EventsExecutor, which serves nothing
        # on this rclpy (`make_executor`); its parameters are read-only anyway.
        super().__init__('curla_recorder', start_parameter_services=False, **kwargs)
        self.p = p = declare_config(self, RecorderParams, read_only=True)
        problem = seconds_problem('drain_s', p['drain_s'])
        if problem:
            raise ConfigError(problem)
        if p['workers'] < 1:
            raise ConfigError(f'workers must be >= 1, got {p["workers"]}')
        self.recorder: BagRecorder | None = None
        if not p['bag_dir']:
            self.get_logger().warning('bag_dir is empty: nothing to record')
            return
        config = RecordingConfig(camera_every_train=p['camera_every_train'],
                                 camera_every_eval=p['camera_every_eval'])
        table = recorded_topics(p['record_chase'], p['workers'])
        self.recorder = BagRecorder(self, p['bag_dir'], table, config,
                                    continue_bag=p['bag_continue'], last=(topics.EPISODE,))
        self._matching_since = time.monotonic()
        self._match_timer = self.create_timer(0.02, self.join_when_matched)
        self.get_logger().info(
            f'recording {len(table)} topics into {self.recorder.writer.path}'
            + (f' ({p["workers"]} workers)' if p['workers'] > 1 else '')
            + (' (continuing the bag)' if p['bag_continue'] else ''))

    MATCH_WAIT_S = 10.0
    """Wait at most this long for the publishers of every recorded topic to match."""

    def join_when_matched(self) -> bool:
        """Subscribe the episode summaries once the rest have matched; True once done.

        Once means: every other subscription has matched a publisher, or MATCH_WAIT_S
        passed. The trainer starts an episode only when its summaries have a matched reader, and it
        can only see its own topics matched: the graph lists a reader before the sim's
        writer has matched it, and under load the first 18 statuses of a run went unrecorded
        that way. So the recorder's reader of the summaries, the trainer's own topic, comes
        last and says the rest are matched.
        """
        if self.recorder is None or self._matching_since is None:
            return True
        unmatched = self.recorder.unmatched()
        waited = time.monotonic() - self._matching_since
        if unmatched and waited < self.MATCH_WAIT_S:
            return False
        if unmatched:
            self.get_logger().warning(
                f'no publisher matched after {self.MATCH_WAIT_S:.0f} s on '
                f'{", ".join(unmatched)}; recording the rest')
        self.recorder.subscribe_last()
        self._matching_since = None
        self.destroy_timer(self._match_timer)
        return True

    def drain(self, executor) -> None:
        """Take what is still queued: until nothing arrived for QUIET_S, drain_s at most."""
        if self.recorder is None:
            return
        recording = self.recorder.recording
        seen = [recording.total_received, time.monotonic()]

        def quiet() -> bool:
            if recording.total_received != seen[0]:
                seen[:] = [recording.total_received, time.monotonic()]
            return time.monotonic() - seen[1] >= self.QUIET_S

        spin_until(executor, quiet, self.p['drain_s'])

    def destroy_node(self):
        """Finalize the bag and say what it holds."""
        if self.recorder is not None:
            writer = self.recorder.writer
            self.recorder.close()
            got = self.recorder.received
            exit_logger(self).info(
                f'bag closed: {writer.message_count} of {sum(got.values())} received '
                f'messages recorded in {writer.path}')
            self.recorder = None
        return super().destroy_node()


def main(args=None) -> None:
    """Record until SIGINT or SIGTERM, then drain and finalize the bag (exit 0)."""
    import signal

    exit_with_launcher()
    # Our own handlers: rclpy's would shut the context down at once, and what is still
    # queued could then no longer be taken.
    rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    stop: list[int] = []
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda signum, _frame: stop.append(signum))
    node = None
    try:
        node = RecorderNode()
        if node.recorder is not None:
            executor = make_executor(serves=False)
            executor.add_node(node)
            while not stop and rclpy.ok():
                executor.spin_once(timeout_sec=0.2)
            node.drain(executor)
    except ExternalShutdownException:
        pass
    finally:
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()


if __name__ == '__main__':
    main()
