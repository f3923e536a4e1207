"""Per-episode metrics: `metrics.csv` (one row per episode) and TensorBoard scalars.

The CSV columns are the fields of `EpisodeRecord`, in order. Floats are written with
`repr`, so a row reads back bit-identical. Appending is resume-safe: `MetricsWriter`
checks the header of an existing file, drops a partial last line left by a crash, and
`truncate_after` drops rows a resumed run will redo. Files from before the later columns
(LATER_COLUMNS) read with their defaults, and a resumed run's writer rewrites such a
file with the current header before appending. Rows come in the order episodes ended:
with several workers that is not the order of their numbers.
"""

import csv
import io
import os
from collections.abc import Collection
from dataclasses import fields
from pathlib import Path

from curla_agent.tensorboard import ScalarLog
from curla_sim.files import atomic_write_text
from curla_trainer.episode import ROW_NAMES, EpisodeRecord
from curla_trainer.errors import CurlaTrainerError

METRICS_FILE = 'metrics.csv'
COLUMNS = EpisodeRecord.field_names()
# Columns added after files were first written: a file without them still reads (their
# defaults), so published metrics stay plottable.
LATER_COLUMNS = {'total_steps': 0, 'eval_action': '', 'contact_steps': 0, 'worker': 0}
_TYPES = {ROW_NAMES.get(f.name, f.name): f.type for f in fields(EpisodeRecord)}
_TRUE = {'1', 'true', 'True'}
_FALSE = {'0', 'false', 'False'}


class MetricsError(CurlaTrainerError):
    """metrics.csv is missing, has other columns, or holds an unreadable value."""


def _format(value) -> str:
    if isinstance(value, bool):
        return '1' if value else '0'
    if isinstance(value, float):
        return repr(value)
    return str(value)


def _row_text(record: EpisodeRecord) -> str:
    buf = io.StringIO()
    csv.writer(buf, lineterminator='\n').writerow(
        [_format(value) for value in record.as_row().values()]
    )
    return buf.getvalue()


def _parse(name: str, text: str, line: int):
    kind = _TYPES[name]
    try:
        if kind is bool or kind == 'bool':
            if text in _TRUE:
                return True
            if text in _FALSE:
                return False
            raise ValueError(text)
        if kind is int or kind == 'int':
            return int(text)
        if kind is float or kind == 'float':
            return float(text)
        return text
    except ValueError:
        raise MetricsError(f'line {line}: column {name!r} has unreadable value {text!r}') from None


def _header_of(path: Path) -> list[str] | None:
    with path.open(newline='') as f:
        first = f.readline()
    if not first.strip():
        return None
    return next(csv.reader([first]))


class MetricsWriter:
    """Appends one row per finished episode to a metrics.csv (flushed per row)."""

    def __init__(self, path: str | os.PathLike):
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        write_header = True
        if self.path.exists() and self.path.stat().st_size > 0:
            header = _header_of(self.path)
            if header is not None:
                if tuple(header) != COLUMNS:
                    if not _older_columns(header):
                        raise MetricsError(
                            f'{self.path}: columns {header} differ from this code version: '
                            f'{list(COLUMNS)}; write to a new run directory'
                        )
                    # A run from before the later columns, resumed: its rows get their
                    # defaults, so the file keeps one header.
                    _rewrite(self.path, read_records(self.path))
                write_header = False
            _drop_partial_last_line(self.path)
        self._file = self.path.open('a', newline='')
        if write_header:
            self._file.write(','.join(COLUMNS) + '\n')
            self._file.flush()

    def write(self, record: EpisodeRecord) -> None:
        """Append one episode's row."""
        self._file.write(_row_text(record))
        self._file.flush()

    def close(self) -> None:
        """Close the file (rows are already flushed)."""
        self._file.close()

    def __enter__(self) -> 'MetricsWriter':
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def _older_columns(header: list[str]) -> bool:
    """The header of an older file: this version's columns but some later ones."""
    missing = [c for c in COLUMNS if c not in header]
    return (all(c in LATER_COLUMNS for c in missing)
            and list(header) == [c for c in COLUMNS if c in header])


def _rewrite(path: Path, records: list[EpisodeRecord]) -> None:
    atomic_write_text(path, ','.join(COLUMNS) + '\n' + ''.join(_row_text(r) for r in records))


def _drop_partial_last_line(path: Path) -> None:
    data = path.read_bytes()
    if data and not data.endswith(b'\n'):
        path.write_bytes(data[: data.rfind(b'\n') + 1])


def read_records(path: str | os.PathLike) -> list[EpisodeRecord]:
    """Every complete row of a metrics.csv as records (a partial last line is skipped)."""
    path = Path(path)
    if not path.exists():
        raise MetricsError(f'{path}: no such metrics file')
    text = path.read_text()
    if text and not text.endswith('\n'):
        text = text[: text.rfind('\n') + 1]
    rows = list(csv.reader(io.StringIO(text)))
    if not rows:
        return []
    header = rows[0]
    missing = [c for c in COLUMNS if c not in header and c not in LATER_COLUMNS]
    if missing:
        raise MetricsError(f'{path}: missing columns {missing}')
    index = {name: header.index(name) for name in COLUMNS if name in header}
    records = []
    for line, row in enumerate(rows[1:], start=2):
        if not row:
            continue
        values = {name: _parse(name, row[i], line) for name, i in index.items()}
        records.append(EpisodeRecord.from_row({**LATER_COLUMNS, **values}))
    return records


def truncate_after(path: str | os.PathLike, episodes_done: int,
                   drop: Collection[int] = ()) -> int:
    """Keep only rows with episode < episodes_done and not in `drop` (a resume redoes them).

    `drop`: episodes that were in flight at the save (`CurriculumState.lost_episodes`).
    Returns how many rows were dropped. A missing file drops nothing.
    """
    path = Path(path)
    if not path.exists():
        return 0
    records = read_records(path)
    drop = set(drop)
    keep = [r for r in records if r.episode < episodes_done and r.episode not in drop]
    if len(keep) == len(records) and path.read_bytes().endswith(b'\n'):
        return 0
    _rewrite(path, keep)
    return len(records) - len(keep)


# Scalars logged per episode; the x axis is the training-episode count, as in the paper.
TB_SCALARS = ('laps', 'avg_speed_kmh', 'distance_m', 'collisions_per_km', 'episode_return',
              'steps')


class TensorBoardLogger(ScalarLog):
    """TensorBoard scalars per episode under `train/` or `eval/` (torch imported lazily)."""

    def log(self, record: EpisodeRecord) -> None:
        """Write the record's scalars at step = its training-episode count.

        Evaluation episodes go under `eval/`, those of the paper's greedy action under
        `eval_mean/` (a run evaluating with both gets two curves, not one zigzag).
        """
        prefix = 'train'
        if record.evaluation:
            prefix = 'eval_mean' if record.eval_action == 'mean' else 'eval'
        values = {name: getattr(record, name) for name in TB_SCALARS}
        values['stage'] = record.stage
        self.log_scalars(values, record.train_episode, prefix=f'{prefix}/')
