"""Train the VAE: Adam, early stopping on the validation loss, atomic checkpoints, resume.

Output directory OUT::

    OUT/config.json       the VAEConfig used (a resume must use the same one)
    OUT/checkpoint.pt     latest state: model, optimizer, counters, history, RNG (per epoch)
    OUT/best.pt           model state dict at the best validation loss (float32)
    OUT/history.json      per-epoch train / val reconstruction and KL, wall seconds
    OUT/tb/               TensorBoard scalars train/* and val/* (recon, kl, loss)

Every file is written to a temporary name and moved into place with os.replace, so an
interruption leaves the previous checkpoint intact; rerunning with the same OUT resumes
at the next epoch with the same epoch and step counters.
"""

import json
import math
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from curla_agent.errors import CurlaAgentError
from curla_agent.vae import data
from curla_agent.vae.config import Target, VAEConfig
from curla_agent.vae.loss import (
    LossTerms,
    bce_per_sample,
    ce_per_sample,
    kl_to_standard_normal,
    negative_elbo,
)
from curla_agent.vae.model import VAE, to_input
from curla_sim.files import atomic_open

# Settings a resumed run may change (how long / how hard to train, not what is trained).
_RESUMABLE_CHANGES = ('max_epochs', 'patience', 'min_delta', 'num_threads')


@dataclass(frozen=True)
class TrainResult:
    """Where training ended."""

    epochs: int
    """Epochs completed in total (including before a resume)."""
    global_step: int
    """Optimizer steps taken in total."""
    best_epoch: int
    """Epoch (1-based) with the lowest validation loss."""
    best_val_loss: float
    """That validation loss, nats per image."""
    stopped_early: bool
    """True when patience ran out before max_epochs."""
    out_dir: Path
    """The output directory."""


def save_atomic(obj, path: Path) -> None:
    """torch.save to a temporary file in the same directory, then os.replace."""
    with atomic_open(path) as f:
        torch.save(obj, f)


def batch_loss(model: VAE, images: np.ndarray, seg: np.ndarray, cfg: VAEConfig,
               sample: bool = True) -> LossTerms:
    """Negative ELBO of one uint8 batch (the reconstruction target follows cfg.target)."""
    x = to_input(torch.from_numpy(np.ascontiguousarray(images)))
    out = model(x, sample=sample)
    if cfg.target is Target.RGB:
        recon = bce_per_sample(out.logits, x)
    else:
        recon = ce_per_sample(out.logits, torch.from_numpy(np.ascontiguousarray(seg)))
    return negative_elbo(recon, kl_to_standard_normal(out.mu, out.logvar), cfg.beta)


@torch.no_grad()
def evaluate_loss(model: VAE, split: data.Split, cfg: VAEConfig) -> dict[str, float]:
    """Mean loss / recon / KL per image over a split, with fixed reparameterisation noise."""
    model.eval()
    totals = np.zeros(3)
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(cfg.seed + 1)
        for idx in data.batch_indices(len(split), cfg.batch_size, None):
            terms = batch_loss(model, split.images[idx], split.seg[idx], cfg)
            totals += np.array([t.item() for t in terms]) * len(idx)
    loss, recon, kl = totals / max(len(split), 1)
    return {'loss': loss, 'recon': recon, 'kl': kl}


def train(cfg: VAEConfig, data_dir: Path, out_dir: Path, progress: bool = True,
          max_batches: int | None = None) -> TrainResult:
    """Train (or resume) until patience or cfg.max_epochs; max_batches caps an epoch (tests)."""
    from torch.utils.tensorboard import SummaryWriter
    from tqdm import tqdm

    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    torch.set_num_threads(cfg.num_threads)
    meta = data.read_meta(data_dir)
    classes = meta.get('num_classes', cfg.num_classes)
    if cfg.target is Target.SEGMENTATION and classes != cfg.num_classes:
        raise CurlaAgentError(f'dataset has num_classes={meta["num_classes"]} but the config '
                              f'says {cfg.num_classes}; pass --num-classes {meta["num_classes"]}')
    train_split = data.load_split(data_dir, 'train')
    val_split = data.load_split(data_dir, 'val')
    if len(train_split) == 0 or len(val_split) == 0:
        raise data.DatasetError(f'{data_dir}: train and val must both be non-empty')

    config_path = out_dir / 'config.json'
    ckpt_path = out_dir / 'checkpoint.pt'
    torch.manual_seed(cfg.seed)
    model = VAE(cfg)
    optimizer = torch.optim.Adam(model.parameters(), lr=cfg.learning_rate)
    state = {'epoch': 0, 'global_step': 0, 'best_val_loss': math.inf, 'best_epoch': 0,
             'bad_epochs': 0, 'history': []}
    if ckpt_path.exists():
        saved_cfg = json.loads(config_path.read_text()) if config_path.exists() else {}
        changed = sorted(k for k, v in cfg.to_dict().items()
                         if k not in _RESUMABLE_CHANGES and saved_cfg.get(k, v) != v)
        if changed:
            raise CurlaAgentError(f'{out_dir} holds a run with a different config (fields '
                                  f'{changed}); resume with the same settings or use a new --out')
        ckpt = torch.load(ckpt_path, weights_only=True)
        model.load_state_dict(ckpt['model'])
        optimizer.load_state_dict(ckpt['optimizer'])
        torch.set_rng_state(ckpt['torch_rng'])
        state = {k: ckpt[k] for k in state}
    data.write_json_atomic(config_path, cfg.to_dict())

    writer = SummaryWriter(str(out_dir / 'tb'), purge_step=state['global_step'] or None)
    stopped_early = state['bad_epochs'] >= cfg.patience
    try:
        while state['epoch'] < cfg.max_epochs and not stopped_early:
            epoch = state['epoch'] + 1
            epoch_start = time.monotonic()
            model.train()
            rng = np.random.default_rng([cfg.seed, epoch])
            batches = data.batch_indices(len(train_split), cfg.batch_size, rng)[:max_batches]
            sums = np.zeros(3)
            seen = 0
            bar = tqdm(batches, desc=f'vae {cfg.target.value} epoch {epoch}', unit='batch',
                       disable=not progress, leave=False)
            for idx in bar:
                terms = batch_loss(model, train_split.images[idx], train_split.seg[idx], cfg)
                optimizer.zero_grad(set_to_none=True)
                terms.loss.backward()
                optimizer.step()
                state['global_step'] += 1
                values = [t.item() for t in terms]
                sums += np.array(values) * len(idx)
                seen += len(idx)
                writer.add_scalar('train/loss_step', values[0], state['global_step'])
                bar.set_postfix(loss=f'{values[0]:.1f}', kl=f'{values[2]:.1f}')
            train_means = dict(zip(('loss', 'recon', 'kl'), (sums / seen).tolist(), strict=True))
            val = evaluate_loss(model, val_split, cfg)
            for name in ('loss', 'recon', 'kl'):
                writer.add_scalar(f'train/{name}', train_means[name], state['global_step'])
                writer.add_scalar(f'val/{name}', val[name], state['global_step'])
            writer.flush()
            state['epoch'] = epoch
            state['history'].append({'epoch': epoch, 'step': state['global_step'],
                                     **{f'train_{k}': v for k, v in train_means.items()},
                                     **{f'val_{k}': float(v) for k, v in val.items()},
                                     'seconds': round(time.monotonic() - epoch_start, 3)})
            if val['loss'] < state['best_val_loss'] - cfg.min_delta:
                state.update(best_val_loss=float(val['loss']), best_epoch=epoch, bad_epochs=0)
                save_atomic(model.state_dict(), out_dir / 'best.pt')
            else:
                state['bad_epochs'] += 1
            stopped_early = state['bad_epochs'] >= cfg.patience
            save_atomic({'model': model.state_dict(), 'optimizer': optimizer.state_dict(),
                         'torch_rng': torch.get_rng_state(), **state}, ckpt_path)
            data.write_json_atomic(out_dir / 'history.json', {'history': state['history']})
            # one line per epoch with or without the bar (logs of background runs need it)
            tqdm.write(f'epoch {epoch}: train {train_means["loss"]:.2f} val {val["loss"]:.2f}'
                       f' (recon {val["recon"]:.2f} kl {val["kl"]:.2f})'
                       f' best {state["best_val_loss"]:.2f}@{state["best_epoch"]}')
    finally:
        writer.close()
    return TrainResult(state['epoch'], state['global_step'], state['best_epoch'],
                       state['best_val_loss'], stopped_early, out_dir)
