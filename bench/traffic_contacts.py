"""What an agent touches in traffic: its contacts in one `curla eval --traffic 20` episode.

A traffic evaluation reports collisions per km; this says what they are. It drives the
agent's deterministic evaluation episode (the lap start, 20 cars, `--seed` the traffic
seed, as `curla eval --traffic 20 --episodes 1 --seed S`) and reports:

- `contact_events`: rising edges of contact (the collisions `curla eval` counts), split by
  the other car's lane: the ego's own (the car ahead, in practice: pushing on it) or
  another (a side contact, the ego off its lane centre);
- `first_contact_m`: the distance driven to the first one (the goal allows about none over
  3 laps), with the ego's lateral offset d and the range sensor's gap there;
- `brake_closing`: the mean brake command in the states where the range sensor reads a car
  within 15 m and closing at more than 1 m/s, against `brake_elsewhere` (every other
  state): whether the policy brakes for the car ahead at all. The gap and closing speed
  come from the sim's status, so this works for agents without the sensor too.

    .venv/bin/python bench/traffic_contacts.py runs/screens/<run>      # a table
    .venv/bin/python bench/traffic_contacts.py <run or policy> --json
"""

import argparse
import json
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

CLOSE_M = 15.0
"""A car this near ahead (bumper to bumper) ..."""
CLOSING_MPS = 1.0
"""... and closing faster than this: a state where a driver brakes."""


class ContactLog:
    """Per state: the status and the brake commanded; per contact event, its other car."""

    def __init__(self):
        self.rows = []      # (gap, closing, brake commanded, in contact)
        self.events = []    # (distance m, same lane, d, gap)
        self._touching = False

    def __call__(self, world, res, action) -> None:
        from curla_sim.types import Control

        st = res.status
        touching = st.collision_intensity > 0
        if touching and not self._touching:
            lane = world.car_lane(st.collision_other)
            same = None if lane is None else lane == world.episode_config.lane
            # the status's laps are the episode's signed progress (the world's LapCounter)
            self.events.append((st.laps * world.track.length, same, st.d, st.gap_m))
        self._touching = touching
        self.rows.append((st.gap_m, st.closing_mps, Control.from_action(action).brake,
                          touching))

    def summary(self) -> dict:
        rows = np.array(self.rows, dtype=float).reshape(-1, 4)
        closing = (rows[:, 0] < CLOSE_M) & (rows[:, 1] > CLOSING_MPS)
        first = self.events[0] if self.events else None
        return {
            'states': len(rows),
            'contact_share': float(rows[:, 3].mean()) if len(rows) else 0.0,
            'contact_events': len(self.events),
            'own_lane_events': sum(e[1] is True for e in self.events),
            'other_lane_events': sum(e[1] is False for e in self.events),
            'first_contact_m': None if first is None else round(first[0], 1),
            'first_contact_own_lane': None if first is None else first[1],
            'first_contact_d_m': None if first is None else round(first[2], 2),
            'first_contact_gap_m': None if first is None else round(first[3], 2),
            'closing_states': int(closing.sum()),
            'brake_closing': float(rows[closing, 2].mean()) if closing.any() else None,
            'brake_elsewhere': float(rows[~closing, 2].mean()) if (~closing).any() else None,
        }


def measure(agent: str, seed: int = 0, max_steps: int = 0) -> dict:
    """The contact summary of `agent`'s evaluation episode among 20 cars (traffic `seed`)."""
    from curla_trainer.evaluate import evaluate, resolve_agent

    log = ContactLog()
    record, = evaluate(resolve_agent(agent), 1, traffic=20, seed=seed,
                       max_episode_steps=max_steps, echo=None, observe=log)
    return {'agent': agent, 'seed': seed, 'laps': record.laps,
            'avg_speed_kmh': record.avg_speed_kmh, 'collisions': record.collisions,
            **log.summary()}


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    parser.add_argument('agent', help='a run directory, checkpoint or policy file '
                                      '(as `curla eval --agent`)')
    parser.add_argument('--seed', type=int, default=0, help='traffic seed (default 0)')
    parser.add_argument('--max-steps', type=int, default=0,
                        help='end the episode after this many states (0: the 3 laps)')
    parser.add_argument('--json', action='store_true')
    args = parser.parse_args(argv)
    out = measure(args.agent, args.seed, args.max_steps)
    if args.json:
        print(json.dumps(out))
    else:
        for key, value in out.items():
            print(f'{key:24s} {value:.3f}' if isinstance(value, float) else
                  f'{key:24s} {value}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
