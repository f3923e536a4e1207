import pytest

from curla_sim.files import atomic_open, atomic_write_bytes, atomic_write_text


@pytest.mark.unit
def test_atomic_write_replaces_whole_files_and_creates_parents(tmp_path):
    path = tmp_path / 'a' / 'b.txt'
    assert atomic_write_text(path, 'one') == path
    atomic_write_bytes(path, b'two')
    assert path.read_bytes() == b'two'
    assert sorted(p.name for p in path.parent.iterdir()) == ['b.txt']


@pytest.mark.unit
def test_a_failed_write_keeps_the_old_file_and_leaves_no_temporary(tmp_path):
    path = tmp_path / 'state.json'
    atomic_write_text(path, 'old')
    with pytest.raises(RuntimeError), atomic_open(path, 'w') as f:
        f.write('half of the new')
        raise RuntimeError('killed mid-write')
    assert path.read_text() == 'old'
    assert [p.name for p in tmp_path.iterdir()] == ['state.json']
    with pytest.raises(ValueError, match="mode 'w' or 'wb'"), atomic_open(path, 'a'):
        pass
