"""Checkpoint files: written atomically, read back with `torch.load(weights_only=True)`."""

import os
from pathlib import Path

import torch

from curla_agent.errors import CheckpointError
from curla_sim.files import atomic_open


def save_checkpoint(path: str | os.PathLike, state: dict) -> Path:
    """Write `state` (tensors, numbers, strings, containers) to `path` atomically.

    The file is written next to its destination and moved over it with os.replace, so a
    crash mid-write leaves the previous checkpoint intact, never a truncated one.
    """
    with atomic_open(path) as f:
        torch.save(state, f)
    return Path(path)


def load_checkpoint(path: str | os.PathLike) -> dict:
    """Read a checkpoint written by `save_checkpoint` (no arbitrary pickles are executed)."""
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f'no checkpoint at {path}; save one first or give an existing file')
    try:
        return torch.load(path, map_location='cpu', weights_only=True)
    except Exception as exc:  # any unreadable file becomes one clear error
        raise CheckpointError(f'cannot read checkpoint {path}: {exc}') from exc
