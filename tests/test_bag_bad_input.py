"""Bad input: a truncated bag reads up to its last whole chunk; others fail in one line."""

import shutil
import subprocess
import sys
import warnings

import pytest

from curla_sim.ros import topics
from curla_trainer.bag import BagError, BagReader, BagTruncatedWarning, BagWriter
from curla_trainer.bag.info import bag_info
from curla_trainer.bag.synthetic import joint_state, string

N = 300


@pytest.fixture(scope='module')
def bag(tmp_path_factory):
    """A closed bag of many small chunks, and where each chunk ends in the file."""
    from mcap.records import Chunk, DataEnd
    from mcap.stream_reader import StreamReader, breakup_chunk

    path = tmp_path_factory.mktemp('bags') / 'run'
    with BagWriter(path, chunk_size=2048, flush_every_s=0) as writer:
        writer.add_topic(topics.STATUS, 'sensor_msgs/msg/JointState')
        writer.add_topic(topics.EPISODE, 'std_msgs/msg/String')
        for k in range(N):
            ns = 1_000_000_000 + k * 50_000_000
            writer.write(topics.STATUS, joint_state(ns, {'step': k, 'speed_kmh': 3.0 * k}),
                         10 + k, ns)
            if k % 100 == 99:
                writer.write(topics.EPISODE, string(f'{{"episode": {k // 100}}}'), 10 + k, ns)
    # (end offset of each chunk, messages in the file up to it), from the intact file
    ends, total = [], 0
    with open(path / 'run_0.mcap', 'rb') as f:
        reader = StreamReader(f, emit_chunks=True)
        for record in reader.records:
            if isinstance(record, Chunk):
                total += sum(1 for r in breakup_chunk(record) if type(r).__name__ == 'Message')
                ends.append((f.tell(), total))
            if isinstance(record, DataEnd):
                break
    assert len(ends) > 10 and total == N + 3
    return path, ends


def _cut(src, dst, size):
    shutil.copytree(src, dst)
    mcap = dst / f'{src.name}_0.mcap'
    data = (src / f'{src.name}_0.mcap').read_bytes()[:size]
    mcap.unlink()
    (dst / f'{dst.name}_0.mcap').write_bytes(data)
    meta = (src / 'metadata.yaml').read_text().replace(f'{src.name}_0.mcap',
                                                       f'{dst.name}_0.mcap')
    (dst / 'metadata.yaml').write_text(meta)
    return dst


@pytest.mark.unit
@pytest.mark.parametrize('where', ['mid_chunk_3', 'chunk_7_end', 'mid_last_chunk',
                                   'in_summary'])
def test_truncated_bag_reads_to_last_whole_chunk(bag, tmp_path, where):
    path, ends = bag
    size, expected = {
        'mid_chunk_3': (ends[2][0] + 37, ends[2][1]),   # chunk 4 is cut: chunks 1-3 remain
        'chunk_7_end': (ends[6][0] + 1, ends[6][1]),   # one byte into the next record
        'mid_last_chunk': (ends[-1][0] - 100, ends[-2][1]),
        'in_summary': ((path / 'run_0.mcap').stat().st_size - 40, ends[-1][1]),
    }[where]
    cut = _cut(path, tmp_path / 'cut', size)
    with pytest.warns(BagTruncatedWarning, match='before its summary'):
        got = list(BagReader(cut).messages())
    assert len(got) == expected
    assert [m.log_time_ns for m in got if m.topic == topics.STATUS] == \
        list(range(10, 10 + len([m for m in got if m.topic == topics.STATUS])))
    info = bag_info(cut)
    assert info.message_count == expected and len(info.warnings) == 1
    out = subprocess.run([sys.executable, '-m', 'curla_trainer.cli', 'bag', 'info', str(cut)],
                         capture_output=True, text=True)
    assert out.returncode == 0
    assert out.stderr.startswith('curla bag: warning: ') and out.stderr.count('\n') == 1
    assert f'messages:  {expected}' in out.stdout


@pytest.mark.unit
def test_intact_bag_has_no_warning(bag):
    path, ends = bag
    with warnings.catch_warnings():
        warnings.simplefilter('error')
        assert len(list(BagReader(path).messages())) == ends[-1][1]


def _error_line(path):
    out = subprocess.run([sys.executable, '-m', 'curla_trainer.cli', 'bag', 'info', str(path)],
                         capture_output=True, text=True)
    assert out.returncode == 1
    assert 'Traceback' not in out.stderr and out.stderr.count('\n') == 1, out.stderr
    assert out.stderr.startswith('curla bag: error: ')
    return out.stderr


@pytest.mark.unit
def test_corrupted_chunk_is_an_error(bag, tmp_path):
    path, ends = bag
    cut = _cut(path, tmp_path / 'bad', (path / 'run_0.mcap').stat().st_size)
    data = bytearray((cut / 'bad_0.mcap').read_bytes())
    middle = (ends[3][0] + ends[4][0]) // 2  # inside chunk 5's compressed data
    data[middle:middle + 16] = b'\xff' * 16
    (cut / 'bad_0.mcap').write_bytes(bytes(data))
    with pytest.raises(BagError, match='corrupted after byte|does not decompress'):
        list(BagReader(cut).messages())
    assert 'bad_0.mcap' in _error_line(cut)


@pytest.mark.unit
def test_non_bag_paths_are_errors(tmp_path):
    (tmp_path / 'empty').mkdir()
    with pytest.raises(BagError, match='is not a bag: no metadata.yaml'):
        BagReader(tmp_path / 'empty')
    assert 'is not a bag' in _error_line(tmp_path / 'empty')
    with pytest.raises(BagError, match='does not exist'):
        BagReader(tmp_path / 'nope')
    (tmp_path / 'text.mcap').write_text('hello, not an mcap file')
    with pytest.raises(BagError, match='not an MCAP file'):
        BagReader(tmp_path / 'text.mcap')
    assert 'not an MCAP file' in _error_line(tmp_path / 'text.mcap')
    (tmp_path / 'notes.txt').write_text('x')
    with pytest.raises(BagError, match='expected a bag directory or a .mcap file'):
        BagReader(tmp_path / 'notes.txt')
    (tmp_path / 'badmeta').mkdir()
    (tmp_path / 'badmeta' / 'metadata.yaml').write_text('just: [a, list')
    with pytest.raises(BagError, match='is not rosbag2 metadata'):
        BagReader(tmp_path / 'badmeta')
    (tmp_path / 'sqlite').mkdir()
    (tmp_path / 'sqlite' / 'metadata.yaml').write_text(
        'rosbag2_bagfile_information:\n  storage_identifier: sqlite3\n'
        '  topics_with_message_count: []\n')
    with pytest.raises(BagError, match="storage 'sqlite3' is not supported"):
        BagReader(tmp_path / 'sqlite')


@pytest.mark.unit
def test_a_writer_puts_the_header_on_disk_before_any_flush(tmp_path):
    path = tmp_path / 'fresh'
    writer = BagWriter(path, flush_every_s=0)   # chunks reach the disk only at close
    writer.add_topic(topics.STATUS, 'sensor_msgs/msg/JointState')
    writer.write(topics.STATUS, joint_state(1, {'step': 0}), 1, 1)
    # What a SIGKILL now would leave: the bytes on disk, read through another handle.
    data = (path / 'fresh_0.mcap').read_bytes()
    writer.close()
    assert data.startswith(b'\x89MCAP0\r\n') and len(data) > 8
    killed = tmp_path / 'killed'
    killed.mkdir()
    (killed / 'killed_0.mcap').write_bytes(data)
    reader = BagReader(killed)
    with pytest.warns(BagTruncatedWarning, match='before its summary'):
        assert list(reader.messages()) == []
    assert len(list(BagReader(path).messages())) == 1


@pytest.mark.unit
@pytest.mark.parametrize('head', [b'', b'\x89MC'])
def test_a_file_killed_before_its_magic_is_read_as_empty_with_a_warning(bag, tmp_path,
                                                                        head):
    path, ends = bag
    both = tmp_path / 'two'
    both.mkdir()
    (both / 'two_0.mcap').write_bytes(head)    # the recorder killed at once
    shutil.copy(path / 'run_0.mcap', both / 'two_1.mcap')   # its restart's file
    with pytest.warns(BagTruncatedWarning, match='less than an MCAP header'):
        reader = BagReader(both)
    assert len(list(reader.messages())) == ends[-1][1]
    assert len(reader.warnings) == 1 and 'two_0.mcap' in reader.warnings[0]
    alone = tmp_path / 'alone.mcap'
    alone.write_bytes(head)
    with pytest.warns(BagTruncatedWarning, match='nothing read from it'):
        reader = BagReader(alone)
    assert list(reader.messages()) == []
    (tmp_path / 'short.mcap').write_bytes(b'MCAP')   # short, but no MCAP prefix
    with pytest.raises(BagError, match='not an MCAP file'):
        BagReader(tmp_path / 'short.mcap')
