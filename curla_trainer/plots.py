"""The paper's figures from metrics.csv: distance (laps) and average speed, train and eval.

Each figure plots one metric against the training-episode count (evaluation episodes sit at
the count of training episodes done before them), the raw curve faint behind its
TensorBoard-style smoothed curve (debiased EMA, weight 0.999 as in the paper), one colour
per run with the agent name in the legend. We add collisions per km. A run that evaluates
with both actions gets one evaluation curve per action (the paper's greedy clip(mean)
dashed).
"""

import json
import math
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from curla_trainer.episode import EpisodeRecord
from curla_trainer.errors import CurlaTrainerError
from curla_trainer.metrics import METRICS_FILE, read_records

PAPER_SMOOTHING = 0.999
CONFIG_FILES = ('config.json', 'config.yaml', 'config.yml')


class PlotError(CurlaTrainerError):
    """A run directory cannot be plotted (no metrics.csv, no episodes of a kind)."""


@dataclass(frozen=True)
class FigureSpec:
    """One output figure."""

    filename: str
    """PNG file name in the output directory."""
    title: str
    """Figure title."""
    field: str
    """EpisodeRecord field on the y axis."""
    evaluation: bool
    """Evaluation episodes (True) or training episodes (False)."""
    ylabel: str
    """Y axis label."""


FIGURES = (
    FigureSpec('train_distance_laps.png', 'Training: distance travelled', 'laps', False,
               'distance (laps)'),
    FigureSpec('eval_distance_laps.png', 'Evaluation: distance travelled', 'laps', True,
               'distance (laps)'),
    FigureSpec('train_avg_speed_kmh.png', 'Training: average speed', 'avg_speed_kmh', False,
               'average speed (km/h)'),
    FigureSpec('eval_avg_speed_kmh.png', 'Evaluation: average speed', 'avg_speed_kmh', True,
               'average speed (km/h)'),
    FigureSpec('train_collisions_per_km.png', 'Training: collisions per km',
               'collisions_per_km', False, 'collisions / km'),
    FigureSpec('eval_collisions_per_km.png', 'Evaluation: collisions per km',
               'collisions_per_km', True, 'collisions / km'),
)


def ema_tensorboard(values, weight: float = PAPER_SMOOTHING) -> np.ndarray:
    """TensorBoard's scalar smoothing: a debiased exponential moving average.

    last = last * w + (1 - w) * x over the finite points, shown as last / (1 - w**n) with n
    the number of finite points so far (no debias when w == 1); non-finite points pass
    through unchanged (TensorBoard's vz_line_chart `resmoothDataset`).
    """
    if not 0.0 <= weight <= 1.0:
        raise PlotError(f'smoothing weight must be in [0, 1], got {weight}')
    out = np.empty(len(values), dtype=float)
    last = 0.0
    count = 0
    for i, value in enumerate(values):
        value = float(value)
        if not math.isfinite(value):
            out[i] = value
            continue
        last = last * weight + (1.0 - weight) * value
        count += 1
        debias = 1.0 - weight**count if weight != 1.0 else 1.0
        out[i] = last / debias
    return out


@dataclass
class Run:
    """One run directory's episodes and the name its curves carry."""

    path: Path
    """The run directory."""
    agent: str
    """Agent name for the legend."""
    records: list[EpisodeRecord]
    """Every episode of metrics.csv."""


def _agent_from_config(run_dir: Path) -> str | None:
    for name in CONFIG_FILES:
        path = run_dir / name
        if not path.exists():
            continue
        if path.suffix == '.json':
            data = json.loads(path.read_text())
        else:
            import yaml

            data = yaml.safe_load(path.read_text())
        if isinstance(data, dict):
            for candidate in (data, data.get('curriculum'), data.get('trainer')):
                if isinstance(candidate, dict) and isinstance(candidate.get('agent'), str):
                    return candidate['agent']
    return None


def load_run(run_dir: str | os.PathLike) -> Run:
    """Read a run directory: metrics.csv and the agent name (config, then metrics, then dir)."""
    run_dir = Path(run_dir)
    metrics = run_dir / METRICS_FILE
    if not metrics.exists():
        raise PlotError(f'{run_dir}: no {METRICS_FILE}; is this a run directory?')
    records = read_records(metrics)
    agent = _agent_from_config(run_dir)
    if agent is None:
        agents = {r.agent for r in records if r.agent}
        agent = agents.pop() if len(agents) == 1 else run_dir.name
    return Run(run_dir, agent, records)


def _labels(runs: list[Run]) -> list[str]:
    names = [r.agent for r in runs]
    return [
        f'{r.agent} ({r.path.name})' if names.count(r.agent) > 1 else r.agent for r in runs
    ]


def eval_actions(run: Run) -> list[str]:
    """The evaluation actions of the run's evaluation rows, in first-seen order."""
    return list(dict.fromkeys(r.eval_action for r in run.records if r.evaluation))


def series(run: Run, spec: FigureSpec,
           action: str | None = None) -> tuple[np.ndarray, np.ndarray]:
    """(training-episode count, value) of the run's episodes of the figure's kind.

    `action` keeps only the evaluation episodes of that evaluation action (None: all).
    In x order: with several workers metrics.csv holds episodes as they ended.
    """
    chosen = sorted((r for r in run.records if r.evaluation == spec.evaluation
                     and (action is None or r.eval_action == action)),
                    key=lambda r: r.train_episode)
    x = np.array([r.train_episode for r in chosen], dtype=float)
    y = np.array([float(getattr(r, spec.field)) for r in chosen], dtype=float)
    return x, y


def plot_runs(
    runs: list[Run], out_dir: str | os.PathLike, smoothing: float = PAPER_SMOOTHING
) -> list[Path]:
    """Write every figure of FIGURES for the runs overlaid; returns the files written.

    A figure for which no run has episodes of its kind is skipped.
    """
    import matplotlib

    matplotlib.use('Agg')
    import matplotlib.pyplot as plt

    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    labels = _labels(runs)
    colours = plt.rcParams['axes.prop_cycle'].by_key()['color']
    written = []
    for spec in FIGURES:
        curves = []  # (run index, label, line style, x, y)
        for i, (run, label) in enumerate(zip(runs, labels, strict=True)):
            actions = eval_actions(run) if spec.evaluation else []
            if len(actions) < 2:
                curves.append((i, label, '-', *series(run, spec)))
                continue
            for action in actions:
                curves.append((i, f'{label} ({action or "?"})', '--' if action == 'mean' else '-',
                               *series(run, spec, action)))
        if not any(len(x) for *_, x, _ in curves):
            continue
        fig, ax = plt.subplots(figsize=(6.4, 4.0), dpi=100)
        for i, label, style, x, y in curves:
            if not len(x):
                continue
            colour = colours[i % len(colours)]
            ax.plot(x, y, color=colour, alpha=0.2, linewidth=0.8, linestyle=style)
            ax.plot(x, ema_tensorboard(y, smoothing), color=colour, linewidth=1.8,
                    linestyle=style, label=label)
        ax.set_title(spec.title)
        ax.set_xlabel('training episodes')
        ax.set_ylabel(spec.ylabel)
        ax.grid(True, alpha=0.3)
        ax.legend(title=f'EMA {smoothing:g}', loc='best')
        fig.tight_layout()
        path = out_dir / spec.filename
        fig.savefig(path)
        plt.close(fig)
        written.append(path)
    return written
