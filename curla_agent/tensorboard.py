"""TensorBoard scalars for every writer of the project: the agent's PPO metrics, the trainer's.

One place opens torch's SummaryWriter, and lazily, since importing it costs seconds.
"""

import os


class ScalarLog:
    """Scalars under a log directory; torch's SummaryWriter is imported when one is opened."""

    def __init__(self, logdir: str | os.PathLike):
        from torch.utils.tensorboard import SummaryWriter  # heavy: only when used

        self._writer = SummaryWriter(log_dir=str(logdir))

    def log_scalars(self, values: dict[str, float], step: int, prefix: str = '') -> None:
        """Write `prefix + name` = value for every item, at `step`."""
        for name, value in values.items():
            self._writer.add_scalar(f'{prefix}{name}', float(value), int(step))

    def flush(self) -> None:
        """Flush pending events to disk."""
        self._writer.flush()

    def close(self) -> None:
        """Flush and close."""
        self._writer.close()
