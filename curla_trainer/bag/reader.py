"""Read a rosbag2 MCAP directory (or a bare .mcap) front to back, tolerating a killed run.

The reader streams the file record by record, so a bag whose writer was killed (no
summary, or cut in the middle of a chunk) is read up to its last complete chunk with a
`BagTruncatedWarning`. Anything else wrong (not a directory of a bag, bad magic, a chunk
that fails its CRC or does not decompress, unreadable metadata.yaml) raises `BagError`
with a message naming the file and the problem.
"""

import dataclasses
import struct
import warnings
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import NamedTuple

import yaml
from mcap.exceptions import InvalidMagic, McapError
from mcap.records import Channel, Footer, Message, Schema
from mcap.stream_reader import StreamReader

from curla_trainer.bag.writer import QosSpec
from curla_trainer.errors import CurlaTrainerError

MCAP_MAGIC = b'\x89MCAP0\r\n'


def _reader_error(exc: Exception) -> bool:
    """Errors that mean unreadable bytes (as opposed to a bug in this code)."""
    if isinstance(exc, (McapError, struct.error, ValueError, UnicodeDecodeError, MemoryError,
                        EOFError)):
        return True
    return type(exc).__module__.split('.')[0] in ('zstandard', 'lz4', '_lz4')


class BagError(CurlaTrainerError):
    """A path is not a readable bag; the message names the file and what is wrong."""


class BagTruncatedWarning(UserWarning):
    """The .mcap ends before its summary: a killed run, read up to the last whole chunk."""


@dataclass(frozen=True)
class TopicInfo:
    """One recorded topic as metadata.yaml (or the MCAP channel) describes it."""

    name: str
    type_name: str
    count: int
    qos: tuple[QosSpec, ...]


class BagMessage(NamedTuple):
    """One recorded message: serialized CDR bytes plus its two timestamps."""

    topic: str
    type_name: str
    log_time_ns: int
    """Receive time (wall clock of the recorder)."""
    publish_time_ns: int
    """Header stamp (sim time) where the message has one, else the receive time."""
    data: bytes


def _bag_message(record: Message, channel: Channel, schema: Schema | None) -> BagMessage:
    return BagMessage(channel.topic, schema.name if schema else '', record.log_time,
                      record.publish_time, record.data)


def _load_metadata(path: Path) -> dict:
    try:
        data = yaml.safe_load(path.read_text())
        info = data['rosbag2_bagfile_information']
        info['topics_with_message_count']
        return info
    except (OSError, yaml.YAMLError, KeyError, TypeError) as exc:
        raise BagError(
            f'{path} is not rosbag2 metadata ({type(exc).__name__}: {exc}); '
            'expected a rosbag2_bagfile_information mapping'
        ) from None


class BagReader:
    """A bag opened for reading: `topics`, `messages()`, `decoded()`, `warnings`."""

    def __init__(self, path):
        path = Path(path)
        if not path.exists():
            raise BagError(f'no such bag: {path} does not exist')
        self.metadata: dict | None = None
        if path.is_dir():
            meta = path / 'metadata.yaml'
            if meta.is_file():
                self.metadata = _load_metadata(meta)
                if self.metadata.get('storage_identifier') != 'mcap':
                    raise BagError(
                        f'{meta}: storage {self.metadata.get("storage_identifier")!r} is not '
                        'supported; only mcap bags are'
                    )
                files = [path / f for f in self.metadata.get('relative_file_paths', [])]
            else:
                files = sorted(path.glob('*.mcap'))
            if not files:
                raise BagError(
                    f'{path} is not a bag: no metadata.yaml with relative_file_paths and '
                    'no .mcap file in it'
                )
            missing = [str(f) for f in files if not f.is_file()]
            if missing:
                raise BagError(f'{path}: metadata.yaml lists missing files {missing}')
        elif path.suffix == '.mcap':
            files = [path]
        else:
            raise BagError(f'{path} is not a bag: expected a bag directory or a .mcap file')
        self.path = path
        self.files = files
        self.warnings: list[str] = []
        self._unwritten: set[Path] = set()
        """Files too short to hold the MCAP magic: skipped by `_records`."""
        self._check_magic()

    def _check_magic(self) -> None:
        for file in self.files:
            with open(file, 'rb') as handle:
                head = handle.read(8)
            if len(head) < len(MCAP_MAGIC) and MCAP_MAGIC.startswith(head):
                # What a writer killed before its magic reached the disk leaves: no data.
                self._unwritten.add(file)
                self._warn(f'{file} holds {len(head)} bytes, less than an MCAP header '
                           '(killed before its first write?): nothing read from it')
            elif head != MCAP_MAGIC:
                raise BagError(f'{file} is not an MCAP file (bad magic {head[:8]!r})')

    @property
    def size_bytes(self) -> int:
        """Total size of the bag's files on disk."""
        extra = [self.path / 'metadata.yaml'] if self.path.is_dir() else []
        return sum(f.stat().st_size for f in [*self.files, *extra] if f.is_file())

    @property
    def topics(self) -> dict[str, TopicInfo]:
        """The topics from metadata.yaml (counts as of its last refresh)."""
        if self.metadata is None:
            return self._topics_from_channels()
        out = {}
        for entry in self.metadata['topics_with_message_count']:
            meta = entry['topic_metadata']
            qos = meta.get('offered_qos_profiles') or []
            if isinstance(qos, str):  # metadata version <= 8: a YAML string
                qos = yaml.safe_load(qos) or []
            out[meta['name']] = TopicInfo(
                meta['name'], meta['type'], int(entry.get('message_count', 0)),
                tuple(QosSpec.from_metadata(q) for q in qos),
            )
        return out

    def _topics_from_channels(self) -> dict[str, TopicInfo]:
        topics: dict[str, TopicInfo] = {}

        def on_channel(channel: Channel, schema: Schema | None) -> None:
            profiles = yaml.safe_load(channel.metadata.get('offered_qos_profiles', '')) or []
            topics[channel.topic] = TopicInfo(
                channel.topic, schema.name if schema else '', 0,
                tuple(QosSpec.from_metadata(q) for q in profiles))

        counts: dict[str, int] = {}
        for _record, channel, _schema in self._message_records(on_channel=on_channel):
            counts[channel.topic] = counts.get(channel.topic, 0) + 1
        return {t: dataclasses.replace(info, count=counts.get(t, 0))
                for t, info in topics.items()}

    def _records(self) -> Iterator:
        for file in self.files:
            if file in self._unwritten:
                continue
            size = file.stat().st_size
            with open(file, 'rb') as handle:
                handle.seek(max(0, size - 8))
                # a finished file ends with the magic again (after its footer)
                complete = size > 8 and handle.read(8) == MCAP_MAGIC
                handle.seek(0)
                reader = StreamReader(handle, validate_crcs=True)
                offset = 0
                try:
                    for record in reader.records:
                        offset = handle.tell()
                        yield record
                        if isinstance(record, Footer):
                            break
                except InvalidMagic as exc:
                    raise BagError(f'{file} is not a complete MCAP file: {exc}') from None
                except Exception as exc:  # mcap, struct, zstd and lz4 errors
                    at_end = handle.tell() >= size
                    if not complete and at_end:
                        # the writer was killed: the last record is cut short
                        self._warn(
                            f'{file} ends at byte {size} before its summary (killed run?): '
                            f'read up to the last complete chunk (byte {offset})'
                        )
                        continue
                    if not _reader_error(exc):
                        raise
                    raise BagError(
                        f'{file} is corrupted after byte {offset}: '
                        f'{type(exc).__name__}: {exc}'
                    ) from None

    def _warn(self, text: str) -> None:
        if text not in self.warnings:
            self.warnings.append(text)
            warnings.warn(text, BagTruncatedWarning, stacklevel=3)

    def _message_records(self, topics: Iterable[str] | None = None, on_channel=None
                         ) -> Iterator[tuple[Message, Channel, Schema | None]]:
        """Each Message record (of `topics`) with its Channel and Schema, in file order.

        `topics` is a collection of names or a predicate on a name (`name -> bool`).
        The one place schemas and channels are tracked; `on_channel(channel, schema)` sees
        every channel as it is declared, with or without messages.
        """
        if topics is None or callable(topics):
            match = topics
        else:
            match = set(topics).__contains__
        schemas: dict[int, Schema] = {}
        channels: dict[int, Channel] = {}
        chosen: dict[int, bool] = {}
        for record in self._records():
            if isinstance(record, Message):
                channel = channels[record.channel_id]
                if match is None or chosen[record.channel_id]:
                    yield record, channel, schemas.get(channel.schema_id)
            elif isinstance(record, Schema):
                schemas[record.id] = record
            elif isinstance(record, Channel):
                channels[record.id] = record
                chosen[record.id] = match is None or bool(match(record.topic))
                if on_channel is not None:
                    on_channel(record, schemas.get(record.schema_id))

    def messages(self, topics: Iterable[str] | None = None) -> Iterator[BagMessage]:
        """Every message in file order (= receive order), optionally of some topics only."""
        for record, channel, schema in self._message_records(topics):
            yield _bag_message(record, channel, schema)

    def scan(self, decode: Iterable[str] | None = None,
             topics: Iterable[str] | None = None,
             keep=None) -> Iterator[tuple[BagMessage, object]]:
        """Every message (of `topics`, default all); those of `decode` topics are decoded.

        `topics` is a collection of names or a predicate on a name. Yields (message,
        decoded object or None). `keep(message) -> bool`, when given, drops messages
        before they are decoded. Decoding uses mcap_ros2 and the schema
        embedded in the file, so no message package is needed.
        """
        from mcap_ros2.decoder import DecoderFactory

        factory = DecoderFactory()
        decode = set(decode or ())
        decoders: dict[int, object] = {}
        for record, channel, schema in self._message_records(topics):
            msg = _bag_message(record, channel, schema)
            if keep is not None and not keep(msg):
                continue
            if channel.topic not in decode:
                yield msg, None
                continue
            decoder = decoders.get(record.channel_id)
            if decoder is None:
                decoder = factory.decoder_for(channel.message_encoding, schema)
                if decoder is None:
                    raise BagError(
                        f'{self.path}: topic {channel.topic} is not cdr + ros2msg '
                        f'({channel.message_encoding!r}); it cannot be decoded'
                    )
                decoders[record.channel_id] = decoder
            try:
                obj = decoder(record.data)
            except (McapError, struct.error, ValueError, IndexError) as exc:
                raise BagError(
                    f'{self.path}: a {msg.type_name} message on {msg.topic} does not '
                    f'decode with its schema: {exc}'
                ) from None
            yield msg, obj

    def decoded(self, topics: Iterable[str]) -> Iterator[tuple[BagMessage, object]]:
        """Messages of `topics` with their decoded content."""
        topics = set(topics)
        yield from self.scan(decode=topics, topics=topics)
