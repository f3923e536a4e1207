"""PNGs of one recorded episode: the trajectory on the track map, and its timelines."""

from pathlib import Path

import numpy as np

from curla_trainer.bag.analyze import EpisodeAnalysis


def _pyplot():
    import matplotlib

    matplotlib.use('Agg')
    import matplotlib.pyplot as plt

    return plt


def _series(analysis: EpisodeAnalysis, name: str, source: str = 'status') -> np.ndarray:
    return np.array([getattr(s, source).get(name, np.nan) for s in analysis.steps], float)


def _title(analysis: EpisodeAnalysis) -> str:
    r = analysis.record
    kind = 'evaluation' if r.evaluation else 'training'
    return (f'episode {r.episode} ({kind}): {r.laps:.2f} laps, {r.avg_speed_kmh:.1f} km/h, '
            f'{r.collisions} collisions, return {r.episode_return:.1f}, '
            f'{r.termination.value}')


def plot_trajectory(analysis: EpisodeAnalysis, path, track=None) -> Path:
    """The ego's path on the track map (edges, lane lines), coloured by speed in km/h."""
    from matplotlib.collections import LineCollection

    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(7, 6), dpi=110)
    if track is not None:
        for k in range(track.n_lanes + 1):
            lateral = -track.half_width + k * track.lane_width
            line = track.polyline(lateral)
            line = np.vstack([line, line[:1]])
            edge = k in (0, track.n_lanes)
            ax.plot(line[:, 0], line[:, 1], color='0.3' if edge else '0.7',
                    lw=1.2 if edge else 0.8, ls='-' if edge else '--', zorder=1)
    x, y = _series(analysis, 'x'), _series(analysis, 'y')
    speed = _series(analysis, 'speed_kmh')
    if len(x) >= 2:
        points = np.stack([x, y], axis=1)
        segments = np.stack([points[:-1], points[1:]], axis=1)
        lc = LineCollection(segments, cmap='viridis', linewidths=2.5, zorder=2)
        lc.set_array(0.5 * (speed[:-1] + speed[1:]))
        ax.add_collection(lc)
        fig.colorbar(lc, ax=ax, label='speed (km/h)')
    if len(x):
        ax.plot(x[0], y[0], 'o', color='tab:green', zorder=3, label='start')
        ax.plot(x[-1], y[-1], 's', color='tab:red', zorder=3, label='end')
        hits = _series(analysis, 'collision_intensity') > 0
        if hits.any():
            ax.plot(x[hits], y[hits], 'x', color='tab:red', ms=7, zorder=4, label='contact')
        ax.legend(loc='best', fontsize=8)
    ax.set_aspect('equal')
    ax.autoscale()
    ax.set_xlabel('x (m)')
    ax.set_ylabel('y (m)')
    ax.set_title(_title(analysis), fontsize=8)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
    return Path(path)


def plot_timeline(analysis: EpisodeAnalysis, path) -> Path:
    """Speed, lateral offset d, reward and collision intensity against episode time."""
    plt = _pyplot()
    stamps = np.array([s.stamp_ns for s in analysis.steps], float)
    t = (stamps - stamps[0]) / 1e9 if len(stamps) else stamps
    fig, axes = plt.subplots(4, 1, figsize=(8, 7), dpi=110, sharex=True)
    rows = [
        (_series(analysis, 'speed_kmh'), 'speed (km/h)', 'tab:blue'),
        (_series(analysis, 'd'), 'd (m)', 'tab:orange'),
        (_series(analysis, 'reward', 'reward'), 'reward', 'tab:green'),
        (_series(analysis, 'collision_intensity'), 'collision (N s)', 'tab:red'),
    ]
    for ax, (values, label, color) in zip(axes, rows, strict=True):
        ax.plot(t, values, color=color, lw=1.0)
        ax.set_ylabel(label, fontsize=8)
        ax.grid(alpha=0.3)
    axes[1].axhline(0.0, color='0.5', lw=0.6)
    axes[-1].set_xlabel('episode time (s, sim)')
    axes[0].set_title(_title(analysis), fontsize=8)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
    return Path(path)
