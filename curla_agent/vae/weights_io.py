"""Shipped VAE weights: float16 state dicts of the encoder and the decoder, one file each.

Files `curla_agent/vae/weights/{target}_encoder.pt` and `{target}_decoder.pt` (target
'rgb' or 'segmentation'). Each is a plain dict loadable with `torch.load(path,
weights_only=True)`::

    {'format': 'curla-vae-weights', 'version': 1, 'part': 'encoder' | 'decoder',
     'config': VAEConfig.to_dict(), 'metrics': {validation figures}, 'state_dict': {...}}

The encoder file holds the conv stack and both dense heads (mean and log-variance).
"""

from pathlib import Path

import torch

from curla_agent.errors import CurlaAgentError
from curla_agent.vae.config import Target, VAEConfig
from curla_agent.vae.model import VAE
from curla_sim.configtools import parse_enum

FORMAT = 'curla-vae-weights'
VERSION = 1
WEIGHTS_DIR = Path(__file__).resolve().parent / 'weights'
PARTS = ('encoder', 'decoder')


class WeightsError(CurlaAgentError):
    """A weights file is missing or is not a curla VAE weights file."""


def shipped_path(target: 'Target | str', part: str = 'encoder') -> Path:
    """Path of the shipped weights of one target and part."""
    if part not in PARTS:
        raise WeightsError(f'unknown weights part {part!r}; valid: {", ".join(PARTS)}')
    return WEIGHTS_DIR / f'{parse_enum(Target, target).value}_{part}.pt'


def export(model: VAE, out_dir: Path, metrics: dict | None = None) -> dict[str, Path]:
    """Write the model's encoder and decoder as float16 files into out_dir; return paths."""
    from curla_agent.vae.train import save_atomic

    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    paths = {}
    for part in PARTS:
        module = getattr(model, part)
        state = {k: v.detach().to(torch.float16).clone() for k, v in module.state_dict().items()}
        payload = {'format': FORMAT, 'version': VERSION, 'part': part,
                   'config': model.cfg.to_dict(), 'metrics': dict(metrics or {}),
                   'state_dict': state}
        paths[part] = out_dir / f'{model.cfg.target.value}_{part}.pt'
        save_atomic(payload, paths[part])
    return paths


def read(path: Path) -> dict:
    """Load and check one weights file (weights_only=True: no code runs on load)."""
    path = Path(path)
    if not path.is_file():
        raise WeightsError(f'weights file {path} not found (shipped files are in {WEIGHTS_DIR}; '
                           '`curla vae rebuild` recreates them)')
    try:
        payload = torch.load(path, map_location='cpu', weights_only=True)
    except Exception as exc:  # truncated, corrupted or unsafe: one clear error
        raise WeightsError(f'cannot read weights file {path}: {type(exc).__name__}: '
                           f'{str(exc).splitlines()[0]}') from None
    if not isinstance(payload, dict) or payload.get('format') != FORMAT:
        raise WeightsError(f'{path} is not a {FORMAT} file (expected a dict with format={FORMAT})')
    return payload


def load_vae(target: 'Target | str' = Target.SEGMENTATION, encoder_path: Path | None = None,
             decoder_path: Path | None = None) -> VAE:
    """Full float32 VAE from an encoder and a decoder file (shipped ones by default)."""
    enc = read(encoder_path or shipped_path(target, 'encoder'))
    dec = read(decoder_path or shipped_path(enc['config']['target'], 'decoder'))
    if enc['config'] != dec['config']:
        raise WeightsError('encoder and decoder files come from different configs')
    model = VAE(VAEConfig.from_dict(enc['config']))
    model.encoder.load_state_dict({k: v.float() for k, v in enc['state_dict'].items()})
    model.decoder.load_state_dict({k: v.float() for k, v in dec['state_dict'].items()})
    return model.eval()
