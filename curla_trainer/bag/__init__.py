"""Run recording and analysis: a rosbag2 MCAP writer, a tolerant reader, the `curla bag` tools.

Pure cores (no rclpy): `writer.BagWriter`, `reader.BagReader`, `policy.RecordingConfig`,
`recording.Recording` (what the recorder does with each received message). The rclpy sides
are `curla_trainer.ros.recorder_node` (the recorder node, over `curla_trainer.ros.recorder`)
and `curla_trainer.ros.bag_player` (`curla bag play`).
"""

from curla_trainer.bag.policy import RecordingConfig, keep_message
from curla_trainer.bag.reader import BagError, BagMessage, BagReader, BagTruncatedWarning
from curla_trainer.bag.writer import BagWriteError, BagWriter, Compression, QosSpec

__all__ = [
    'BagError', 'BagMessage', 'BagReader', 'BagTruncatedWarning', 'BagWriteError',
    'BagWriter', 'Compression', 'QosSpec', 'RecordingConfig', 'keep_message',
]
