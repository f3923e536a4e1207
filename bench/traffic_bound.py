"""What the traffic goal asks of any driver: an ideal follower in the ego's lane.

The traffic episode of `curla eval --traffic 20` puts 20 cars on the lap, in both lanes,
each wanting a speed drawn from 30-70 km/h (the traffic model's IDM, no lane changes). A
driver that stays in its lane ends up behind the slowest car ahead of it, and it sees a
car only from about 20-30 m (bench/vae_cars.py). This drives a perfect car follower (IDM
with the ego's target speed, on the same traffic model and seeds) in the ego's lane for
3 laps from the lap start and reports, per traffic seed:

- `avg_kmh`: its average speed over the 3 laps, with full sight and full brakes: what
  lane-keeping in this traffic allows at best (the goal asks >= 35 km/h);
- `collisions_per_km` for a follower that sees `--sight` m ahead and can slow down at
  most as hard as the ego can: with the throttle closed (the paper's action space has no
  brake: drag, rolling resistance and engine braking, from the ego's force model), and
  with a brake of 2 m/s^2 and full brakes. A contact is counted once, and the follower
  then takes its leader's speed (a bump, not a crash).

    .venv/bin/python bench/traffic_bound.py            # a table
    .venv/bin/python bench/traffic_bound.py --json     # one JSON object
"""

import argparse
import json
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from curla_sim.track import DEFAULT_TRACK, get_track  # noqa: E402
from curla_sim.traffic import TrafficConfig, TrafficModel, idm_accel  # noqa: E402
from curla_sim.vehicle import VehicleConfig, drive_force  # noqa: E402

DT = 0.05
"""The control period, s."""
TARGET_KMH = 60.0
"""The reward's target speed (eqs 7-8), the follower's desired speed."""


def coast_decel(kmh: float = TARGET_KMH, vehicle: VehicleConfig | None = None) -> float:
    """The ego's deceleration with the throttle closed and no brake at `kmh`, m/s^2."""
    vehicle = vehicle or VehicleConfig()
    return -drive_force(kmh / 3.6, 0.0, 0.0, vehicle) / vehicle.mass


def follow(seed: int, cars: int = 20, laps: float = 3.0, decel_max: float = np.inf,
           sight_m: float = np.inf, target_kmh: float = TARGET_KMH, lane: int = 0,
           track: str = DEFAULT_TRACK) -> dict:
    """Drive an IDM follower in `lane` from the lap start for `laps` laps among `cars`.

    The follower sees the nearest car ahead in its lane only within `sight_m`, and brakes
    at most `decel_max` m/s^2 (IDM asks up to its own comfortable limit and beyond). Its
    acceleration is the traffic model's IDM, capped at the ego's 1.5 m/s^2 as theirs.
    """
    length = get_track(track).length
    cfg = TrafficConfig()
    model = TrafficModel(length, get_track(track).n_lanes, cfg)
    model.spawn(cars, np.random.default_rng(seed), 0.0)
    v0 = target_kmh / 3.6
    s = v = dist = t = 0.0
    collisions, touching = 0, False
    in_lane = model.lane == lane
    while dist < laps * length:
        gap, lead_v = np.inf, 0.0
        if in_lane.any():
            ahead = np.where(in_lane, (model.s - s) % length, np.inf)
            j = int(np.argmin(ahead))
            if ahead[j] - cfg.car_length <= sight_m:
                gap, lead_v = ahead[j] - cfg.car_length, float(model.v[j])
        if np.isfinite(gap):
            a = float(idm_accel(v, v0, gap, v - lead_v, cfg))
        else:
            a = float(idm_accel(v, v0, 1e6, 0.0, cfg))
        a = max(a, -decel_max)
        model.step(DT, s, lane, v)
        v = max(v + a * DT, 0.0)
        if np.isfinite(gap) and gap - (v - lead_v) * DT <= 0.0:
            collisions += 0 if touching else 1
            touching, v = True, min(v, lead_v)
        else:
            touching = False
        s = (s + v * DT) % length
        dist += v * DT
        t += DT
    return {'seed': seed, 'avg_kmh': dist / t * 3.6, 'collisions': collisions,
            'collisions_per_km': collisions / (dist / 1000.0),
            'slowest_in_lane_kmh': float(model.v0[in_lane].min() * 3.6) if in_lane.any()
            else None}


def measure(seeds=range(5), sight_m: float = 25.0, cars: int = 20) -> dict:
    """Per seed: the bound with full sight and brakes, and collisions by braking ability."""
    brakes = {'coast': coast_decel(), 'brake_2': 2.0,
              'full_brake': -drive_force(TARGET_KMH / 3.6, 0.0, 1.0, VehicleConfig())
              / VehicleConfig().mass}
    rows = []
    for seed in seeds:
        row = follow(seed, cars)
        row['by_brake'] = {name: follow(seed, cars, decel_max=decel, sight_m=sight_m)
                           for name, decel in brakes.items()}
        rows.append(row)
    return {'cars': cars, 'sight_m': sight_m, 'target_kmh': TARGET_KMH,
            'decel_m_s2': brakes, 'rows': rows,
            'avg_kmh_mean': float(np.mean([r['avg_kmh'] for r in rows]))}


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--seeds', type=int, nargs='+', default=list(range(5)),
                        help='traffic seeds (curla eval --traffic 20 uses 0-4)')
    parser.add_argument('--sight', type=float, default=25.0,
                        help='how far ahead the limited follower sees a car, m')
    parser.add_argument('--cars', type=int, default=20)
    parser.add_argument('--json', action='store_true')
    args = parser.parse_args(argv)
    result = measure(args.seeds, args.sight, args.cars)
    if args.json:
        print(json.dumps(result, indent=2))
        return 0
    names = list(result['decel_m_s2'])
    print(f'{args.cars} cars, target {TARGET_KMH:.0f} km/h; a limited follower sees '
          f'{args.sight:.0f} m; decelerations: '
          + ', '.join(f'{n} {d:.2f} m/s^2' for n, d in result['decel_m_s2'].items()))
    print(f"{'seed':>4}  {'bound km/h':>10}  {'slowest in lane':>15}  "
          + '  '.join(f'{n + " contacts (/km)":>24}' for n in names))
    for r in result['rows']:
        print(f"{r['seed']:>4}  {r['avg_kmh']:>10.1f}  {r['slowest_in_lane_kmh']:>15.1f}  "
              + '  '.join(f"{c['collisions']:>17d} ({c['collisions_per_km']:.2f})"
                          for c in (r['by_brake'][n] for n in names)))
    print(f"mean bound {result['avg_kmh_mean']:.1f} km/h")
    return 0


if __name__ == '__main__':
    sys.exit(main())
