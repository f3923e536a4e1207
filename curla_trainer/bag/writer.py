"""A rosbag2-layout MCAP writer from serialized messages: `DIR/<name>_0.mcap` + `metadata.yaml`.

Pure Python (mcap + yaml, no rclpy): the trainer node hands it the CDR bytes it received
with `raw=True`, so nothing is re-serialized. The layout is what Jazzy `ros2 bag` writes
(metadata version 9, storage `mcap`, `ros2msg` schemas with the full concatenated
definition, channel metadata `offered_qos_profiles` + `topic_type_hash`), so the bag opens
in `ros2 bag`, the `mcap` reader, `rosbags` and Foxglove. A killed run still leaves a
usable bag: chunks are flushed and `metadata.yaml` is rewritten every `flush_every_s`.
"""

import os
import time
from dataclasses import dataclass, field
from enum import Enum
from pathlib import Path

import yaml
from mcap.writer import CompressionType
from mcap.writer import Writer as McapWriter

from curla_sim.files import atomic_write_text
from curla_trainer.bag.msgdef import message_definition, type_hash
from curla_trainer.errors import CurlaTrainerError

METADATA_VERSION = 9
"""rosbag2 metadata version of Jazzy (rosbag2 0.26): QoS as a list of named-policy dicts."""
ROS_DISTRO = 'jazzy'
# rmw's infinite duration (RMW_DURATION_INFINITE), as rosbag2 writes an unset deadline.
_INFINITE = {'sec': 9223372036, 'nsec': 854775807}


class BagWriteError(CurlaTrainerError):
    """The bag cannot be written (directory exists, unknown topic, closed writer)."""


class Compression(Enum):
    """Chunk compression of the .mcap file."""

    ZSTD = 'zstd'
    LZ4 = 'lz4'
    NONE = 'none'


@dataclass(frozen=True)
class QosSpec:
    """The QoS a topic was offered with (what `ros2 bag play` re-creates), ROS-free."""

    reliability: str = 'reliable'
    """'reliable' or 'best_effort'."""
    durability: str = 'volatile'
    """'volatile' or 'transient_local'."""
    history: str = 'keep_last'
    """'keep_last' or 'keep_all'."""
    depth: int = 10
    """Queue depth for keep_last."""

    def as_metadata(self) -> dict:
        """The v9 metadata.yaml form of this profile."""
        return {
            'history': self.history,
            'depth': int(self.depth),
            'reliability': self.reliability,
            'durability': self.durability,
            'deadline': dict(_INFINITE),
            'lifespan': dict(_INFINITE),
            'liveliness': 'automatic',
            'liveliness_lease_duration': dict(_INFINITE),
            'avoid_ros_namespace_conventions': False,
        }

    @classmethod
    def from_metadata(cls, data: dict) -> 'QosSpec':
        """Read a profile back from metadata.yaml (v9 names, or v8 integers)."""
        names = {
            'reliability': {1: 'reliable', 2: 'best_effort'},
            'durability': {1: 'transient_local', 2: 'volatile'},
            'history': {1: 'keep_last', 2: 'keep_all'},
        }
        values = {}
        for key, table in names.items():
            raw = data.get(key, getattr(cls, key))
            value = table.get(raw, raw) if isinstance(raw, int) else str(raw)
            values[key] = value if value in table.values() else getattr(cls, key)
        return cls(depth=int(data.get('depth', 10)) or 10, **values)


@dataclass
class _Topic:
    name: str
    type_name: str
    qos: tuple[QosSpec, ...]
    type_hash: str
    channel_id: int
    count: int = 0
    sequence: int = 0


@dataclass
class BagWriter:
    """Write one rosbag2 directory. `add_topic` each topic, `write` bytes, `close` at the end."""

    directory: Path
    """The bag directory to create (must not exist, or be empty)."""
    compression: Compression = Compression.ZSTD
    """Chunk compression (zstd: rendered frames compress well, docs/bag.md "Measured")."""
    chunk_size: int = 1024 * 1024
    """Uncompressed bytes per chunk; a killed run loses at most the chunk in progress."""
    flush_every_s: float = 5.0
    """Wall seconds between chunk flushes + metadata.yaml refreshes (0 = only at close)."""
    share_dirs: tuple = ()
    """Where `.msg` files are looked up (default: the interpreter's `share/`)."""
    continue_bag: bool = False
    """Add a new file to an existing bag directory (a graph restarted after a node died):
    metadata.yaml then lists the earlier files and their counts first."""
    _topics: dict = field(default_factory=dict, init=False, repr=False)

    def __post_init__(self):
        self.directory = Path(self.directory)
        self._earlier = self._earlier_files()
        if not self._earlier and self.directory.exists() and any(self.directory.iterdir()):
            raise BagWriteError(
                f'bag directory {self.directory} exists and is not empty; '
                'choose a new directory'
            )
        self.directory.mkdir(parents=True, exist_ok=True)
        self.file_name = f'{self.directory.name}_{len(self._earlier)}.mcap'
        self._file = open(self.directory / self.file_name, 'wb')
        compression = {
            Compression.ZSTD: CompressionType.ZSTD,
            Compression.LZ4: CompressionType.LZ4,
            Compression.NONE: CompressionType.NONE,
        }[Compression(self.compression)]
        self._mcap = McapWriter(self._file, chunk_size=self.chunk_size, compression=compression)
        self._mcap.start(profile='ros2', library='curla-ros rosbag2 writer')
        # The magic and header on disk now: a writer killed before its first flush (every
        # flush_every_s) leaves a readable empty bag, not an empty file.
        self._file.flush()
        self._schemas: dict[str, int] = {}
        self._first_ns: int | None = None
        self._last_ns: int | None = None
        self._last_flush = time.monotonic()
        self._closed = False
        self.write_metadata()

    def _earlier_files(self) -> list[dict]:
        """With continue_bag, the `files` entries of the bag already in the directory."""
        meta = self.directory / 'metadata.yaml'
        if not (self.continue_bag and meta.is_file()):
            return []
        info = yaml.safe_load(meta.read_text()).get('rosbag2_bagfile_information', {})
        files = list(info.get('files') or [])
        counts = {e['topic_metadata']['name']: int(e.get('message_count', 0))
                  for e in info.get('topics_with_message_count', [])}
        self._earlier_counts = counts
        return files

    @property
    def path(self) -> Path:
        """The .mcap file being written."""
        return self.directory / self.file_name

    @property
    def message_count(self) -> int:
        """Messages written so far, all topics."""
        return sum(t.count for t in self._topics.values())

    def add_topic(self, name: str, type_name: str, qos=(QosSpec(),),
                  msg_definition: str | None = None) -> None:
        """Register a topic: a `ros2msg` schema with the full definition and a `cdr` channel.

        `qos` is a sequence of QosSpec (one per offering publisher) or of metadata dicts.
        `msg_definition` defaults to the concatenated text of the installed `.msg` files.
        """
        self._check_open()
        if name in self._topics:
            if self._topics[name].type_name != type_name:
                raise BagWriteError(
                    f'topic {name} already recorded as {self._topics[name].type_name}, '
                    f'not {type_name}'
                )
            return
        qos = tuple(q if isinstance(q, QosSpec) else QosSpec.from_metadata(q) for q in qos)
        if type_name not in self._schemas:
            text = msg_definition or message_definition(type_name, self.share_dirs or None)
            self._schemas[type_name] = self._mcap.register_schema(
                name=type_name, encoding='ros2msg', data=text.encode()
            )
        digest = type_hash(type_name, self.share_dirs or None)
        channel_id = self._mcap.register_channel(
            topic=name,
            message_encoding='cdr',
            schema_id=self._schemas[type_name],
            metadata={
                'offered_qos_profiles': yaml.safe_dump(
                    [q.as_metadata() for q in qos], sort_keys=False
                ),
                'topic_type_hash': digest,
            },
        )
        self._topics[name] = _Topic(name, type_name, qos, digest, channel_id)

    def write(self, topic: str, data: bytes, log_time_ns: int,
              publish_time_ns: int | None = None) -> None:
        """Append one serialized (CDR) message of a registered topic, unchanged."""
        self._check_open()
        entry = self._topics.get(topic)
        if entry is None:
            raise BagWriteError(
                f'topic {topic} was not added; added topics: {sorted(self._topics)}'
            )
        log_time_ns = int(log_time_ns)
        self._mcap.add_message(
            channel_id=entry.channel_id,
            log_time=log_time_ns,
            publish_time=int(log_time_ns if publish_time_ns is None else publish_time_ns),
            data=bytes(data),
            sequence=entry.sequence,
        )
        entry.sequence = (entry.sequence + 1) & 0xFFFFFFFF
        entry.count += 1
        self._first_ns = log_time_ns if self._first_ns is None else min(self._first_ns,
                                                                          log_time_ns)
        self._last_ns = log_time_ns if self._last_ns is None else max(self._last_ns,
                                                                        log_time_ns)
        if self.flush_every_s > 0 and time.monotonic() - self._last_flush >= self.flush_every_s:
            self.flush()

    def flush(self) -> None:
        """Finish the chunk in progress, push it to disk and refresh metadata.yaml."""
        self._check_open()
        self._mcap.flush()
        os.fsync(self._file.fileno())
        self.write_metadata()
        self._last_flush = time.monotonic()

    def metadata(self) -> dict:
        """The rosbag2 `metadata.yaml` content for what is written so far."""
        start = self._first_ns or 0
        duration = (self._last_ns - self._first_ns) if self._first_ns is not None else 0
        count = self.message_count
        this_file = {
            'path': self.file_name,
            'starting_time': {'nanoseconds_since_epoch': start},
            'duration': {'nanoseconds': duration},
            'message_count': count,
        }
        files = [*self._earlier, this_file]
        earlier_counts = getattr(self, '_earlier_counts', {})
        info = {
            'version': METADATA_VERSION,
            'storage_identifier': 'mcap',
            'duration': {'nanoseconds': duration},
            'starting_time': {'nanoseconds_since_epoch': start},
            'message_count': sum(int(f['message_count']) for f in files),
            'topics_with_message_count': [
                {
                    'topic_metadata': {
                        'name': t.name,
                        'type': t.type_name,
                        'serialization_format': 'cdr',
                        'offered_qos_profiles': [q.as_metadata() for q in t.qos],
                        'type_description_hash': t.type_hash,
                    },
                    'message_count': t.count + earlier_counts.get(t.name, 0),
                }
                for t in self._topics.values()
            ],
            'compression_format': '',
            'compression_mode': '',
            'relative_file_paths': [f['path'] for f in files],
            'files': files,
            'custom_data': None,
            'ros_distro': ROS_DISTRO,
        }
        return {'rosbag2_bagfile_information': info}

    def write_metadata(self) -> None:
        """Write metadata.yaml atomically (a reader never sees half a file)."""
        atomic_write_text(self.directory / 'metadata.yaml',
                          yaml.safe_dump(self.metadata(), sort_keys=False))

    def close(self) -> None:
        """Write the summary (indexes, statistics) and the final metadata.yaml."""
        if self._closed:
            return
        info = yaml.safe_dump(self.metadata()['rosbag2_bagfile_information'], sort_keys=False)
        self._mcap.add_metadata('rosbag2', {'serialized_metadata': info,
                                            'ROS_DISTRO': ROS_DISTRO})
        self._mcap.finish()
        self._file.close()
        self._closed = True
        self.write_metadata()

    def _check_open(self) -> None:
        if getattr(self, '_closed', False):
            raise BagWriteError(f'bag {self.directory} is closed; open a new BagWriter')

    def __enter__(self) -> 'BagWriter':
        return self

    def __exit__(self, *exc) -> None:
        self.close()
