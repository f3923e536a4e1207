"""Does the shipped VAE see the car ahead? Latent change and reconstruction by distance.

The agent sees the road only through the encoder's latent mean, so it can avoid a car only
if the latent changes when one is ahead. For a stopped car placed `d` m ahead in the ego's
lane, at several places on the lap, this compares the frame with that car to the same
frame without it:

- `z_shift`: the distance between the two latent means in units of each dimension's
  spread over an empty lap driven at 50 km/h (root mean square of the per-dimension
  z-scores); for scale, `step_shift` is the same figure between consecutive frames of that
  lap (one 0.05 s step), and `lap_shift` between two frames picked at random on it;
- `car_px`: the car's pixels in the true segmentation mask;
- `recall`: the share of those the segmentation VAE's reconstruction labels vehicle
  (`--target segmentation`, the default; with `rgb` only the latent figures are printed).

    .venv/bin/python bench/vae_cars.py            # a table
    .venv/bin/python bench/vae_cars.py --json     # one JSON object
"""

import argparse
import json
import sys
from pathlib import Path

import numpy as np
import torch

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from curla_agent.vae.config import Target  # noqa: E402
from curla_agent.vae.model import reconstruction, to_input  # noqa: E402
from curla_agent.vae.weights_io import load_vae  # noqa: E402
from curla_sim.camera import SegClass  # noqa: E402
from curla_sim.config import SimConfig  # noqa: E402
from curla_sim.driver import ScriptedDriver  # noqa: E402
from curla_sim.types import Control, EpisodeConfig  # noqa: E402
from curla_sim.world import World  # noqa: E402

DISTANCES_M = (6.0, 10.0, 15.0, 20.0, 30.0, 45.0, 60.0)
PLACES_M = (0.0, 250.0, 400.0, 700.0)


def encode(model, images: list[np.ndarray]) -> tuple[np.ndarray, np.ndarray | None]:
    """Latent means and (segmentation target) reconstructed class ids of uint8 frames."""
    x = to_input(torch.from_numpy(np.stack(images)))
    with torch.no_grad():
        mu, _ = model.encoder(x)
        ids = (reconstruction(model.decoder(mu), model.cfg).numpy()
               if model.cfg.target == Target.SEGMENTATION else None)
    return mu.numpy(), ids


def empty_lap(world: World, steps: int, kmh: float = 50.0) -> list[np.ndarray]:
    """Frames of the empty lap driven by the scripted driver at `kmh`."""
    res = world.reset(EpisodeConfig(traffic=0))
    driver = ScriptedDriver(world.track, target_kmh=kmh)
    frames = []
    for _ in range(steps):
        res = world.step(driver.act(res.status))
        frames.append(res.image)
    return frames


def frame_pair(world: World, place_m: float, d: float):
    """(frame without, frame with a stopped car d m ahead, true segmentation with it)."""
    world.reset(EpisodeConfig(traffic=0, start_s=place_m))
    empty = world.step(Control())
    res = world.reset(EpisodeConfig(traffic=1, seed=0, start_s=place_m))
    world.place_car(0, res.status.progress + d, lane=0)
    with_car = world.step(Control())
    return empty.image, with_car.image, with_car.segmentation


def measure(target: str, distances=DISTANCES_M, places=PLACES_M, lap_steps: int = 400,
            seed: int = 0) -> dict:
    """The figures of the module docstring, per placement (`rows`) and per distance."""
    model = load_vae(target)
    world = World(SimConfig(segmentation=True))
    try:
        lap_mu, _ = encode(model, empty_lap(world, lap_steps))
        std = lap_mu.std(axis=0) + 1e-6

        def shift(a, b):
            return float(np.sqrt(np.mean(((a - b) / std) ** 2)))

        step_shift = float(np.median([shift(lap_mu[k], lap_mu[k + 1])
                                      for k in range(len(lap_mu) - 1)]))
        rng = np.random.default_rng(seed)
        i, j = rng.integers(len(lap_mu), size=(2, 200))
        lap_shift = float(np.median([shift(lap_mu[a], lap_mu[b])
                                     for a, b in zip(i, j, strict=True)]))
        rows = []
        for d in distances:
            for place in places:
                empty, car, seg = frame_pair(world, place, d)
                mu, ids = encode(model, [empty, car])
                truth = seg == SegClass.VEHICLE
                row = {'d_m': d, 'place_m': place, 'z_shift': shift(mu[0], mu[1]),
                       'car_px': int(truth.sum())}
                if ids is not None and truth.any():
                    row['recall'] = float((ids[1][truth] == SegClass.VEHICLE).mean())
                rows.append(row)
    finally:
        world.close()
    by_d = []
    for d in distances:
        mine = [r for r in rows if r['d_m'] == d]
        recalls = [r['recall'] for r in mine if 'recall' in r]
        by_d.append({'d_m': d, 'z_shift': float(np.mean([r['z_shift'] for r in mine])),
                     'car_px': float(np.mean([r['car_px'] for r in mine])),
                     'recall': float(np.mean(recalls)) if recalls else None})
    return {'target': target, 'step_shift': step_shift, 'lap_shift': lap_shift,
            'by_distance': by_d, 'rows': rows}


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--target', choices=[t.value for t in Target],
                        default=Target.SEGMENTATION.value)
    parser.add_argument('--json', action='store_true', help='print one JSON object')
    args = parser.parse_args(argv)
    result = measure(args.target)
    if args.json:
        print(json.dumps(result, indent=2))
        return 0
    print(f'VAE {result["target"]}: latent shift between consecutive frames at 50 km/h '
          f'{result["step_shift"]:.3f}, between random frames of the lap '
          f'{result["lap_shift"]:.3f} (z units)')
    print(f'{"car ahead, m":>12} {"z_shift":>8} {"car px":>7} {"recall":>7}')
    for r in result['by_distance']:
        recall = '-' if r['recall'] is None else f'{r["recall"]:.2f}'
        print(f'{r["d_m"]:12.0f} {r["z_shift"]:8.3f} {r["car_px"]:7.0f} {recall:>7}')
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
