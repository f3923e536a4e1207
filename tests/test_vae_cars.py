"""bench/vae_cars.py: a car placed ahead reaches the frame, the latent and the mask."""


import pytest

from tests.bench_module import bench_module

pytestmark = pytest.mark.unit

vae_cars = bench_module('vae_cars')


def test_a_near_car_moves_the_latent_and_the_mask_far_more_than_a_distant_one():
    result = vae_cars.measure('segmentation', distances=(6.0, 45.0), places=(0.0,),
                              lap_steps=40)
    near, far = result['by_distance']
    assert near['car_px'] > 20 * far['car_px'] > 0
    assert near['z_shift'] > 10 * far['z_shift'] > 0
    assert near['recall'] > 0.5 and far['recall'] < near['recall']
    assert 0 < result['step_shift'] < result['lap_shift']
