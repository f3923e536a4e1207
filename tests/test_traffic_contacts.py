"""bench/traffic_contacts.py: contact events split by lane, and the brake when closing."""

from types import SimpleNamespace

import numpy as np
import pytest

from curla_sim.types import EpisodeConfig, VehicleStatus
from tests.bench_module import bench_module

pytestmark = pytest.mark.unit

contacts = bench_module('traffic_contacts')


class FakeWorld:
    track = SimpleNamespace(length=1000.0)
    episode_config = EpisodeConfig(lane=0)

    def car_lane(self, body):
        return {7: 0, 8: 1}.get(body)


def _res(distance, gap=60.0, closing=0.0, touching=None, d=0.0):
    status = VehicleStatus(
        steer=0.0, throttle=0.5, speed_mps=10.0, d=d, alpha=0.0, progress=distance % 1000.0,
        laps=distance / 1000.0, collision_intensity=0.0 if touching is None else 5.0,
        collision_other=-1 if touching is None else touching, x=0.0, y=0.0, yaw=0.0,
        gap_m=gap, closing_mps=closing)
    return SimpleNamespace(status=status)


def test_contact_events_are_rising_edges_split_by_the_other_cars_lane():
    log, world = contacts.ContactLog(), FakeWorld()
    steps = [  # (distance driven, gap, closing, touching, brake of the action)
        (0.0, 60.0, 0.0, None, 0.0), (20.0, 12.0, 3.0, None, 0.4),
        (30.0, 1.0, 2.0, None, 0.2), (40.0, 0.0, 0.5, 7, 0.0), (41.0, 0.0, 0.0, 7, 0.0),
        (50.0, 60.0, 0.0, None, 0.0), (1060.0, 60.0, 0.0, 8, 0.0)]  # past the lap line
    for distance, gap, closing, touching, brake in steps:
        log(world, _res(distance, gap, closing, touching, d=1.5), np.array([0.0, 0.3, brake]))
    out = log.summary()
    assert out['contact_events'] == 2  # the second state of the first contact is no event
    assert (out['own_lane_events'], out['other_lane_events']) == (1, 1)
    assert out['first_contact_m'] == 40.0 and out['first_contact_own_lane'] is True
    assert out['first_contact_d_m'] == 1.5 and out['first_contact_gap_m'] == 0.0
    assert out['closing_states'] == 2 and out['brake_closing'] == pytest.approx(0.3)
    assert out['brake_elsewhere'] == 0.0 and out['contact_share'] == pytest.approx(3 / 7)
