"""bench/traffic_bound.py: the ideal follower's bound and what braking buys it."""


import pytest

from tests.bench_module import bench_module

pytestmark = pytest.mark.unit

traffic_bound = bench_module('traffic_bound')


def test_an_empty_road_is_driven_near_the_target_without_contact():
    row = traffic_bound.follow(0, cars=0, laps=1.0)
    assert 50.0 < row['avg_kmh'] < traffic_bound.TARGET_KMH  # the start is from rest
    assert row['collisions'] == 0 and row['slowest_in_lane_kmh'] is None


def test_in_traffic_the_slowest_car_ahead_sets_the_pace_and_braking_avoids_contact():
    seen = traffic_bound.follow(0)
    assert seen['collisions'] == 0
    assert seen['avg_kmh'] < seen['slowest_in_lane_kmh'] + 5.0
    coast = traffic_bound.coast_decel()
    assert 0.3 < coast < 0.6  # drag, rolling resistance and engine braking at 60 km/h
    blind = traffic_bound.follow(0, decel_max=coast, sight_m=25.0)
    braking = traffic_bound.follow(0, decel_max=2.0, sight_m=25.0)
    assert blind['collisions'] >= 1 and braking['collisions'] == 0
