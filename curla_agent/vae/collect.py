"""Collect the VAE dataset in the simulator with a scripted, deliberately imperfect driver.

The paper's 9,000 + 1,000 frames were 'collected manually from the driving simulator'.
Here a scripted lane follower (curla_sim.driver.ScriptedDriver) drives, and a schedule
perturbs it so the frames cover what the agent will see while learning:

- target speed redrawn every few seconds: standstill (a share of segments) or uniform
  up to about 100 km/h;
- lateral offset target redrawn too, sometimes out to the lane edge and beyond (the
  off-centre views a learning agent produces), plus sinusoidal weaving;
- steering noise (Gaussian, held for a few steps);
- half of the episodes without traffic, half with 1..K cars;
- a frame is kept only every `every` control steps so consecutive frames differ.

Frames are grouped in episodes of `frames_per_episode`. Each episode is assigned to the
train or the validation split by a permutation drawn from the seed, so the 9,000 / 1,000
split is reproducible and no validation frame is a near-copy of a training frame. Every
episode's randomness comes from (seed, episode index), so an interrupted collection
resumes by redoing only the missing episodes (progress lives in meta.json).
"""

import math
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import NamedTuple

import numpy as np

from curla_agent.errors import ConfigError
from curla_agent.vae import data
from curla_sim.track import DEFAULT_TRACK


@dataclass(frozen=True)
class CollectConfig:
    """How the dataset is collected (paper section 3.1: 9,000 train + 1,000 val frames)."""

    images: int = 10_000
    """Total frames (paper: 10,000 160x80 RGB images)."""
    val_images: int = 1_000
    """Frames of the validation split (paper: 1,000)."""
    frames_per_episode: int = 100
    """Frames kept per episode (an episode is the unit of the train / val split)."""
    every: int = 4
    """Control steps between kept frames (20 Hz control: one frame per 0.2 s)."""
    track: str = DEFAULT_TRACK
    """Simulator track (curla_sim.track.track_names())."""
    max_traffic: int = 10
    """Traffic episodes draw 1..max_traffic cars; the other half have none."""
    traffic_share: float = 0.5
    """Share of episodes with traffic."""
    max_kmh: float = 100.0
    """Top of the target-speed range, km/h (the paper's speeds reach about 100)."""
    standstill_share: float = 0.1
    """Share of speed segments whose target is 0 km/h (stopped views)."""
    segment_steps: tuple[int, int] = (40, 120)
    """Range of control steps between redraws of the speed and offset targets."""
    edge_share: float = 0.3
    """Share of segments aiming near or past the lane edge instead of near the centre."""
    max_offset_m: float = 2.6
    """Largest |offset| target, m (lane half width about 1.75; the episode ends past 3)."""
    weave_amplitude_m: float = 0.6
    """Largest amplitude of the sinusoidal weaving around the offset target, m."""
    steer_noise: float = 0.08
    """Std of the steering noise added to the driver's command."""
    reset_abs_d_m: float = 3.5
    """Restart the episode's drive (new start point) when |d| exceeds this, m."""
    seed: int = 0
    """Seed of the whole collection (split, schedules, traffic)."""

    def __post_init__(self):
        if not 0 < self.val_images < self.images:
            raise ConfigError(f'val_images must be in 1..images-1, got {self.val_images} of '
                              f'{self.images}')
        if self.frames_per_episode < 1 or self.every < 1:
            raise ConfigError('frames_per_episode and every must be >= 1')
        if self.max_traffic < 0 or not 0 <= self.traffic_share <= 1:
            raise ConfigError('max_traffic must be >= 0 and traffic_share in [0, 1]')

    @property
    def train_images(self) -> int:
        """Frames of the training split (paper: 9,000)."""
        return self.images - self.val_images


class EpisodePlan(NamedTuple):
    """Where one collection episode's frames go."""

    index: int
    split: str
    offset: int
    frames: int


def plan_episodes(cfg: CollectConfig) -> list[EpisodePlan]:
    """Split frames into episodes per split, then interleave them by a seeded permutation."""
    chunks = []
    for split, total in (('train', cfg.train_images), ('val', cfg.val_images)):
        for offset in range(0, total, cfg.frames_per_episode):
            chunks.append((split, offset, min(cfg.frames_per_episode, total - offset)))
    order = np.random.default_rng([cfg.seed, 0xC011EC7]).permutation(len(chunks))
    return [EpisodePlan(i, *chunks[j]) for i, j in enumerate(order)]


class Targets(NamedTuple):
    """The schedule's wishes for one control step."""

    kmh: float
    offset_m: float
    steer_noise: float


class Schedule:
    """Per-step speed / offset targets and steering noise for one episode (seeded)."""

    def __init__(self, cfg: CollectConfig, rng: np.random.Generator):
        self.cfg = cfg
        self.rng = rng
        self.left = 0
        self.noise = 0.0
        self.noise_left = 0
        self.t = 0

    def _redraw(self) -> None:
        cfg, rng = self.cfg, self.rng
        self.left = int(rng.integers(cfg.segment_steps[0], cfg.segment_steps[1] + 1))
        if rng.random() < cfg.standstill_share:
            self.kmh = 0.0
        else:
            self.kmh = float(rng.uniform(5.0, cfg.max_kmh))
        if rng.random() < cfg.edge_share:
            self.offset = float(rng.choice([-1, 1]) * rng.uniform(1.2, cfg.max_offset_m))
        else:
            self.offset = float(rng.normal(0.0, 0.4))
        self.weave_amp = float(rng.uniform(0.0, cfg.weave_amplitude_m))
        self.weave_period = float(rng.uniform(30, 120))
        self.weave_phase = float(rng.uniform(0, 2 * math.pi))

    def next(self) -> Targets:
        """Targets for the next control step."""
        if self.left <= 0:
            self._redraw()
        if self.noise_left <= 0:
            self.noise = float(self.rng.normal(0.0, self.cfg.steer_noise))
            self.noise_left = int(self.rng.integers(1, 8))
        self.left -= 1
        self.noise_left -= 1
        self.t += 1
        weave = self.weave_amp * math.sin(2 * math.pi * self.t / self.weave_period
                                          + self.weave_phase)
        offset = float(np.clip(self.offset + weave, -self.cfg.max_offset_m, self.cfg.max_offset_m))
        return Targets(self.kmh, offset, self.noise)


def collect(cfg: CollectConfig, out_dir: Path, progress: bool = True) -> dict:
    """Collect (or finish collecting) a dataset into out_dir; returns the final meta."""
    from tqdm import tqdm

    from curla_sim.driver import ScriptedDriver
    from curla_sim.types import Control, EpisodeConfig
    from curla_sim.world import SegClass, SimConfig, World

    out_dir = Path(out_dir)
    plans = plan_episodes(cfg)
    settings = asdict(cfg)
    settings['segment_steps'] = list(cfg.segment_steps)
    if (out_dir / 'meta.json').exists():
        meta = data.read_meta(out_dir)
        if meta.get('collect') != settings:
            raise ConfigError(f'{out_dir} was collected with other settings; use a new --out '
                              'or the same options to resume')
        if meta.get('complete'):
            return meta
        splits = data.open_for_append(out_dir)
    else:
        sim_cfg = SimConfig(track=cfg.track)
        meta = {'num_classes': len(SegClass), 'class_names': [c.name.lower() for c in SegClass],
                'track': cfg.track, 'collect': settings, 'episodes_done': []}
        splits = data.create(out_dir, {'train': cfg.train_images, 'val': cfg.val_images},
                             sim_cfg.camera.height, sim_cfg.camera.width, meta)
        meta = data.read_meta(out_dir)
    done = set(meta.get('episodes_done', []))
    todo = [p for p in plans if p.index not in done]
    world = World(SimConfig(track=cfg.track, segmentation=True,
                            max_traffic=max(cfg.max_traffic, 1)))
    bar = tqdm(total=cfg.images, initial=cfg.images - sum(p.frames for p in todo),
               desc='vae collect', unit='frame', disable=not progress)
    try:
        track = world.track
        for plan in todo:
            rng = np.random.default_rng([cfg.seed, plan.index])
            with_traffic = rng.random() < cfg.traffic_share and cfg.max_traffic > 0
            traffic = int(rng.integers(1, cfg.max_traffic + 1)) if with_traffic else 0
            schedule = Schedule(cfg, rng)

            def start(rng=rng, traffic=traffic, plan=plan):
                lane = int(rng.integers(0, track.n_lanes))
                ep = EpisodeConfig(seed=int(rng.integers(2**31)) ^ plan.index, traffic=traffic,
                                   start_s=float(rng.uniform(0, track.length)), lane=lane)
                return world.reset(ep), lane

            res, lane = start()
            target = schedule.next()
            driver = ScriptedDriver(track, lane, target.kmh, target.offset_m)
            split = splits[plan.split]
            kept, step = 0, 0
            while kept < plan.frames:
                if step % cfg.every == 0:
                    split.images[plan.offset + kept] = res.image
                    split.seg[plan.offset + kept] = res.segmentation
                    kept += 1
                    bar.update(1)
                target = schedule.next()
                driver.target_kmh, driver.offset_m = target.kmh, target.offset_m
                control = driver.act(res.status)
                if target.kmh <= 0.0:
                    control = control._replace(throttle=0.0)   # coast to a stop (no brake)
                steer = float(np.clip(control.steer + target.steer_noise, -1.0, 1.0))
                res = world.step(Control(steer, control.throttle))
                step += 1
                if abs(res.status.d) > cfg.reset_abs_d_m:
                    res, lane = start()
                    driver = ScriptedDriver(track, lane, target.kmh, target.offset_m)
            for array in (split.images, split.seg):
                array.flush()
            done.add(plan.index)
            meta = data.update_meta(out_dir, episodes_done=sorted(done))
    finally:
        bar.close()
        world.close()
    return data.mark_complete(out_dir, splits)
