"""The VAE dataset on disk: plain uint8 .npy arrays per split plus one meta.json.

Layout of a dataset directory DIR::

    DIR/meta.json            {"format": "curla-vae-dataset", "version": 1, "height": 80,
                              "width": 160, "splits": {"train": 9000, "val": 1000},
                              "num_classes": K, "class_names": [...], "complete": true, ...}
    DIR/train/images.npy     uint8 (N_train, 80, 160, 3) RGB camera frames
    DIR/train/seg.npy        uint8 (N_train, 80, 160) class ids (curla_sim.world.SegClass)
    DIR/val/images.npy       uint8 (N_val, 80, 160, 3)
    DIR/val/seg.npy          uint8 (N_val, 80, 160)

Standard NumPy format, so `np.load(path, mmap_mode='r')` opens any split without reading
it: training touches one batch of pages at a time (10,000 frames are 384 MB of images plus
128 MB of masks; resident memory stays a few batches). The writer preallocates the arrays
with `open_memmap` and fills them in place, so a collection can resume. `meta.json` is
written atomically; `complete` turns true only when every frame has been written.
Extra keys in meta.json (track, seed, collection settings, progress) are kept as given.
"""

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from curla_agent.errors import CurlaAgentError
from curla_sim.files import atomic_write_text

FORMAT = 'curla-vae-dataset'
VERSION = 1
SPLITS = ('train', 'val')


class DatasetError(CurlaAgentError):
    """A dataset directory is missing, incomplete or not in the documented format."""


@dataclass
class Split:
    """One split: images uint8 (N, H, W, 3) and segmentation uint8 (N, H, W), memory-mapped."""

    images: np.ndarray
    seg: np.ndarray

    def __len__(self) -> int:
        return len(self.images)


def write_json_atomic(path: Path, values: dict) -> None:
    """Write JSON to path via a temporary file and os.replace (never a half-written file)."""
    atomic_write_text(path, json.dumps(values, indent=2, sort_keys=True) + '\n')


def read_meta(root: Path) -> dict:
    """Read and check DIR/meta.json."""
    path = Path(root) / 'meta.json'
    if not path.is_file():
        raise DatasetError(f'{path} not found: a dataset dir needs meta.json (curla vae collect)')
    meta = json.loads(path.read_text())
    if meta.get('format') != FORMAT or meta.get('version') != VERSION:
        raise DatasetError(
            f'{path}: format {meta.get("format")!r} v{meta.get("version")}, '
            f'expected {FORMAT!r} v{VERSION}'
        )
    return meta


def create(root: Path, counts: dict[str, int], height: int, width: int,
           meta: dict) -> dict[str, Split]:
    """Preallocate every split (zeros) and write meta.json with complete=False.

    Returns writable memory maps; fill them, then call `mark_complete`.
    """
    root = Path(root)
    splits = {}
    for name in SPLITS:
        n = int(counts.get(name, 0))
        (root / name).mkdir(parents=True, exist_ok=True)
        images = np.lib.format.open_memmap(
            root / name / 'images.npy', mode='w+', dtype=np.uint8, shape=(n, height, width, 3))
        seg = np.lib.format.open_memmap(
            root / name / 'seg.npy', mode='w+', dtype=np.uint8, shape=(n, height, width))
        splits[name] = Split(images, seg)
    full = dict(meta)
    full.update(format=FORMAT, version=VERSION, height=height, width=width,
                splits={name: len(splits[name]) for name in SPLITS}, complete=False)
    write_json_atomic(root / 'meta.json', full)
    return splits


def open_for_append(root: Path) -> dict[str, Split]:
    """Reopen an existing (possibly incomplete) dataset's arrays read-write, to resume."""
    read_meta(root)
    return {name: Split(np.load(Path(root) / name / 'images.npy', mmap_mode='r+'),
                        np.load(Path(root) / name / 'seg.npy', mmap_mode='r+'))
            for name in SPLITS}


def update_meta(root: Path, **values) -> dict:
    """Merge values into meta.json (atomically) and return the new meta."""
    meta = read_meta(root)
    meta.update(values)
    write_json_atomic(Path(root) / 'meta.json', meta)
    return meta


def mark_complete(root: Path, splits: dict[str, Split] | None = None) -> dict:
    """Flush the arrays to disk and set complete=True."""
    for split in (splits or {}).values():
        for array in (split.images, split.seg):
            if isinstance(array, np.memmap):
                array.flush()
    return update_meta(root, complete=True)


def write(root: Path, splits: dict[str, tuple[np.ndarray, np.ndarray]], meta: dict) -> None:
    """Write whole in-memory splits {'train': (images, seg), 'val': ...} as a complete dataset."""
    first = next(iter(splits.values()))[0]
    out = create(root, {k: len(v[0]) for k, v in splits.items()},
                 first.shape[1], first.shape[2], meta)
    for name, (images, seg) in splits.items():
        out[name].images[:] = images
        out[name].seg[:] = seg
    mark_complete(root, out)


def load_split(root: Path, split: str, mmap: bool = True) -> Split:
    """Open one split of a complete dataset (memory-mapped read-only unless mmap=False)."""
    meta = read_meta(root)
    if split not in SPLITS:
        raise DatasetError(f'unknown split {split!r}; valid: {", ".join(SPLITS)}')
    if not meta.get('complete'):
        raise DatasetError(f'{root} is incomplete (collection still running or interrupted; '
                           'rerun `curla vae collect` with the same --out to finish it)')
    mode = 'r' if mmap else None
    images = np.load(Path(root) / split / 'images.npy', mmap_mode=mode)
    seg = np.load(Path(root) / split / 'seg.npy', mmap_mode=mode)
    expected = (meta['splits'][split], meta['height'], meta['width'])
    if images.shape != (*expected, 3) or seg.shape != expected or images.dtype != np.uint8:
        raise DatasetError(f'{root}/{split}: images {images.shape} {images.dtype} / seg '
                           f'{seg.shape}, expected uint8 {(*expected, 3)} / {expected}')
    return Split(images, seg)


def batch_indices(n: int, batch_size: int, rng: np.random.Generator | None) -> list[np.ndarray]:
    """Index batches covering 0..n-1 (shuffled with rng, in order without); each sorted.

    Sorted indices read a memory map front to back; order inside a batch does not matter.
    """
    order = rng.permutation(n) if rng is not None else np.arange(n)
    return [np.sort(order[i:i + batch_size]) for i in range(0, n, batch_size)]


def synthetic(n: int, height: int = 80, width: int = 160, num_classes: int = 3,
              seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Road-like toy frames for tests and smoke runs: sky, a road whose centre shifts.

    Class ids: 0 sky, 1 grass, 2 road (num_classes >= 3). Returns (images, seg).
    """
    rng = np.random.default_rng(seed)
    rows = np.arange(height)[:, None]
    cols = np.arange(width)[None, :]
    images = np.zeros((n, height, width, 3), np.uint8)
    seg = np.zeros((n, height, width), np.uint8)
    horizon = height // 3
    for i in range(n):
        centre = width / 2 + rng.uniform(-0.3, 0.3) * width
        depth = np.clip((rows - horizon) / (height - horizon), 0, 1)
        half = 4 + depth * width * 0.45
        road = (rows >= horizon) & (np.abs(cols - centre * depth - width / 2 * (1 - depth)) < half)
        seg[i] = np.where(rows < horizon, 0, np.where(road, 2, 1))
        palette = np.array([[120, 160, 220], [60, 140, 60], [90, 90, 90]], np.uint8)
        images[i] = palette[seg[i]]
    return images, seg
