"""What goes into a run's bag: every scalar topic always, camera frames by episode kind.

Beyond the paper (which records nothing): evaluation episodes keep every camera frame so
they can be watched (`curla bag export`); training episodes keep every Nth frame, because
at 38 KB a frame a 3,500-episode run would otherwise write tens of GB.
"""

from dataclasses import dataclass

from curla_sim.ros import topics
from curla_trainer.errors import ConfigError

CAMERA_TOPICS = (topics.IMAGE, topics.CHASE_IMAGE, topics.SEGMENTATION)
"""Topics that carry full camera frames (the only ones the rate applies to)."""


@dataclass(frozen=True)
class RecordingConfig:
    """Recording policy of the run's bag (issue 5 'Recording'; not in the paper)."""

    enabled: bool = True
    """Write a bag per run at all (bags/NAME/)."""
    camera_every_train: int = 10
    """Keep every Nth camera frame of a training episode (1 = all, 0 = none)."""
    camera_every_eval: int = 1
    """Keep every Nth camera frame of an evaluation episode (1 = all, 0 = none)."""
    camera_topics: tuple[str, ...] = CAMERA_TOPICS
    """Topics the camera rate applies to; every other topic is recorded in full."""
    flush_every_s: float = 5.0
    """Wall seconds between chunk flushes and metadata.yaml refreshes (killed-run safety)."""
    chunk_size: int = 1024 * 1024
    """Uncompressed MCAP chunk size, bytes (zstd-compressed per chunk)."""

    def __post_init__(self):
        for name in ('camera_every_train', 'camera_every_eval'):
            if int(getattr(self, name)) < 0:
                raise ConfigError(f'{name} must be >= 0 (0 = no frames, 1 = every frame)')
        if self.flush_every_s < 0 or self.chunk_size <= 0:
            raise ConfigError('flush_every_s must be >= 0 and chunk_size > 0')

    def camera_every(self, evaluation: bool) -> int:
        """The camera keep-every-N for an episode kind (0 = none)."""
        return self.camera_every_eval if evaluation else self.camera_every_train


WORKER_RECORDED = (topics.CLOCK, topics.IMAGE, topics.CAMERA_INFO, topics.ODOM, topics.STATUS,
                   topics.COLLISION, topics.LATENT, topics.CONTROL, topics.REWARD)
"""Each rollout worker's topics a bag holds (under /w<k> with several workers)."""

RUN_RECORDED = (topics.EPISODE, topics.AGENT_METRICS)
"""The run's topics a bag holds, one for all workers: the trainer's episode summaries
(each names its `worker`) and the agent's metrics per PPO update."""


def recorded_topic_names(record_chase: bool = False, workers: int = 1) -> list[str]:
    """Every topic a run's bag holds, in the recorder's order.

    With one worker its topics at the root, then the run's, then the chase view (the
    bag of before workers, topic for topic); with several each worker's topics under its
    namespace, worker by worker, then the run's, then each worker's chase view.
    """
    spaces = [topics.worker_namespace(k, workers) for k in range(int(workers))]
    names = [topics.scoped(name, ns) for ns in spaces for name in WORKER_RECORDED]
    names += RUN_RECORDED
    if record_chase:
        names += [topics.scoped(topics.CHASE_IMAGE, ns) for ns in spaces]
    return names


def keep_message(config: RecordingConfig, topic: str, evaluation: bool,
                 frame_index: int) -> bool:
    """Whether to record a message.

    `topic` may be a worker's (/w1/camera/image_raw: the camera rate applies to it too).
    `frame_index` is the frame's step within its episode (0 first; the recorder takes it
    from the status of the frame's stamp), so with N = 10 the frames of steps 0, 10, 20, ...
    are kept.
    """
    if not config.enabled:
        return False
    topic = topics.worker_topic(topic)[1]  # a worker's (/w1/camera/image_raw) as its own
    if topic not in config.camera_topics:
        return True
    every = config.camera_every(evaluation)
    return every > 0 and frame_index % every == 0
