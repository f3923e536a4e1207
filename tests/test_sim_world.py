import subprocess
import sys

import gymnasium as gym
import numpy as np
import pytest

import curla_sim
from curla_sim.driver import ScriptedDriver
from curla_sim.errors import ConfigError
from curla_sim.types import RANGE_M, Control, EpisodeConfig
from curla_sim.vehicle import PlanarState, VehicleConfig, drive_force, planar_force, steer_limit
from curla_sim.world import SegClass, SimConfig, World

pytestmark = pytest.mark.unit


@pytest.fixture(scope='module')
def world():
    w = World(SimConfig(segmentation=True))
    yield w
    w.close()


def test_top_speed_is_above_110_kmh():
    cfg = VehicleConfig()
    # Full throttle still accelerates at 110 km/h ...
    assert drive_force(110 / 3.6, 1.0, 0.0, cfg) > 0.0
    # ... and the force balance (the top speed) lies between 110 and 250 km/h.
    assert drive_force(250 / 3.6, 1.0, 0.0, cfg) < 0.0


def test_parked_car_neither_creeps_nor_spins():
    cfg = VehicleConfig()
    f = planar_force(PlanarState(0.0, 0.0, 0.0), cfg.max_steer_angle, 0.0, 0.0, cfg)
    assert f == (0.0, 0.0, 0.0)


def test_steering_lock_shrinks_with_speed():
    cfg = VehicleConfig()
    assert steer_limit(0.0, cfg) == cfg.max_steer_angle
    assert steer_limit(30.0, cfg) < steer_limit(15.0, cfg) < cfg.max_steer_angle


def test_zero_to_100_kmh_takes_8_to_14_s_in_physics():
    w = World(SimConfig(track='oval'))
    try:
        res = w.reset(EpisodeConfig())
        drv = ScriptedDriver(w.track, target_kmh=300.0)
        t100 = None
        for _ in range(400):
            res = w.step(Control(drv.act(res.status).steer, 1.0))
            if res.status.speed_kmh >= 100.0:
                t100 = res.step * w.config.control_period
                break
        assert t100 is not None and 8.0 <= t100 <= 14.0
    finally:
        w.close()


def test_holds_the_tightest_curve_at_60_kmh(world):
    # The highway's tightest curve is 60 m; a lap at 60 km/h passes through it.
    res = world.reset(EpisodeConfig())
    drv = ScriptedDriver(world.track, target_kmh=60.0)
    worst, speeds = 0.0, []
    while res.status.laps < 1.0 and res.step < 3000:
        res = world.step(drv.act(res.status))
        if world.track.curvature_at(res.status.progress) == pytest.approx(1 / 60.0):
            worst = max(worst, abs(res.status.d))
            speeds.append(res.status.speed_kmh)
    assert res.status.laps >= 1.0
    assert np.mean(speeds) == pytest.approx(60.0, abs=3.0)
    assert worst < 1.0


def test_observation_shapes_and_segmentation_classes(world):
    res = world.reset(EpisodeConfig(traffic=10, seed=2))
    assert res.image.shape == (80, 160, 3) and res.image.dtype == np.uint8
    assert res.segmentation.shape == (80, 160)
    present = set(np.unique(res.segmentation))
    assert {SegClass.SKY, SegClass.GRASS, SegClass.ROAD, SegClass.MARKING} <= present
    assert SegClass.EGO not in present  # the camera never sees its own bonnet
    assert res.step == 0 and res.status.speed_mps == 0.0 and res.status.d == pytest.approx(0)


def test_sim_time_is_monotonic_across_episodes(world):
    world.reset(EpisodeConfig())
    world.step(Control())
    t = world.sim_time_ns
    res = world.reset(EpisodeConfig())
    # The reset takes one control period: every observation has a stamp of its own.
    assert res.sim_time_ns == t + 50_000_000
    assert world.step(Control()).sim_time_ns == t + 100_000_000


def test_bad_episode_configs_are_rejected_with_the_valid_range(world):
    with pytest.raises(ConfigError, match='0..30'):
        world.reset(EpisodeConfig(traffic=31))
    with pytest.raises(ConfigError, match='lane'):
        world.reset(EpisodeConfig(lane=5))
    with pytest.raises(ConfigError, match='substeps'):
        SimConfig(substeps=0)


def test_nan_and_out_of_range_controls_are_sanitized():
    c, changed = Control(float('nan'), 2.0, -1.0).sanitized()
    assert c == Control(0.0, 1.0, 0.0) and changed
    assert Control(0.5, 0.5).sanitized() == (Control(0.5, 0.5, 0.0), False)


def _drive(world, render_between: bool):
    res = world.reset(EpisodeConfig(traffic=6, seed=3))
    drv = ScriptedDriver(world.track, target_kmh=50.0)
    out = []
    for _ in range(30):
        if render_between:
            world.render_chase(96, 54)
            world.render_camera_only()
        res = world.step(drv.act(res.status))
        out.append(res)
    return out


def test_rendering_between_steps_leaves_the_next_observation_bit_identical(world, monkeypatch):
    plain = _drive(world, render_between=False)
    rendered = _drive(world, render_between=True)
    for a, b in zip(plain, rendered, strict=True):
        assert np.array_equal(a.image, b.image)
        assert np.array_equal(a.segmentation, b.segmentation)
        assert np.array_equal(a.collision_impulse, b.collision_impulse)
        assert a.step == b.step and a.status == b.status
    # Rendering reads only the pose: it never projects onto the track, whose hint the
    # next step's projection starts from.
    calls = []
    project = type(world.track).project
    monkeypatch.setattr(type(world.track), 'project',
                        lambda *a: calls.append(a) or project(*a))
    world.render_chase(96, 54)
    world.render_camera_only()
    assert calls == []


def test_rear_ending_a_stopped_car_reports_its_impulse_and_id(world):
    res = world.reset(EpisodeConfig(traffic=1, seed=0))
    world.place_car(0, res.status.progress + 40.0, lane=0)
    drv = ScriptedDriver(world.track, target_kmh=40.0)
    hit = None
    for _ in range(200):
        v_before = res.status.speed_mps
        res = world.step(drv.act(res.status))
        if res.status.collision_intensity > 0:
            hit = (res, v_before)
            break
    assert hit is not None
    res, v_before = hit
    assert res.status.collision_other == world.cars[0]
    # The impulse is physical: the ego's momentum change in that step. The rest of that
    # change is the step's drive force and drag, tens of N over 0.05 s against ~9000 N s.
    dp = world.config.vehicle.mass * abs(v_before - res.status.speed_mps)
    assert res.status.collision_intensity == pytest.approx(dp, rel=0.005)


def test_the_range_sensor_reads_the_gap_and_closing_speed_to_the_car_ahead(world):
    res = world.reset(EpisodeConfig(traffic=2, seed=0))
    start = res.status.progress
    world.place_car(0, start + 30.0, lane=0, speed_mps=5.0)
    world.place_car(1, start + 200.0, lane=0, speed_mps=5.0)
    drv = ScriptedDriver(world.track, target_kmh=40.0)
    readings = []
    for _ in range(300):
        res = world.step(drv.act(res.status))
        st = res.status
        readings.append((st.gap_m, st.closing_mps, st.speed_mps, st.collision_intensity))
        if st.collision_intensity > 0:
            break
    car_length = world.config.traffic_model.car_length
    gap0, closing0, v0, _ = readings[0]
    # bumper to bumper: 30 m between centres less a car length (give or take one step's drive)
    assert gap0 == pytest.approx(30.0 - car_length, abs=0.5)
    assert closing0 == pytest.approx(v0 - 5.0, abs=0.05)
    gaps = [r[0] for r in readings]
    assert gaps[-1] < 1.0 and readings[-1][3] > 0  # closed in to contact
    # the gap changes by the closing speed: slower than the car at first, then closing in
    dt = world.config.control_period
    for before, after in zip(readings[:-2], readings[1:-1], strict=True):
        assert after[0] - before[0] == pytest.approx(-after[1] * dt, abs=0.02)
    assert max(gaps) > gap0 + 1.0 and min(r[1] for r in readings) < 0 < readings[-2][1]
    # the measurement vector with the sensor: (steer, throttle, speed, gap, closing)
    assert res.status.measurements(5)[3:].tolist() == pytest.approx(
        [res.status.gap_m, res.status.closing_mps])
    assert res.status.measurements().shape == (3,)


def test_the_range_sensor_reads_no_car_out_of_reach_or_in_another_lane(world):
    res = world.reset(EpisodeConfig(traffic=2, seed=0))
    start = res.status.progress
    world.place_car(0, start + RANGE_M + 10.0, lane=0, speed_mps=5.0)
    world.place_car(1, start + 20.0, lane=1, speed_mps=5.0)
    res = world.step(Control(0.0, 0.5))
    assert (res.status.gap_m, res.status.closing_mps) == (RANGE_M, 0.0)
    assert [world.car_lane(body) for body in (*world.cars[:3], -1)] == [0, 1, None, None]
    assert (world.reset(EpisodeConfig()).status.gap_m,
            world.step(Control()).status.closing_mps) == (RANGE_M, 0.0)


def test_place_car_refuses_a_car_lane_or_place_that_is_not_there(world):
    world.reset(EpisodeConfig(traffic=1, seed=0))
    for args, message in (((1, 10.0), 'this episode has 1 traffic cars'),
                          ((0, 10.0, 5), 'lanes'),
                          ((0, float('nan')), 'finite')):
        with pytest.raises(ConfigError, match=message):
            world.place_car(*args)


def test_env_passes_the_gymnasium_checker():
    from gymnasium.utils.env_checker import check_env

    env = gym.make(curla_sim.ENV_ID, traffic=3, seed=1)
    try:
        check_env(env.unwrapped, skip_render_check=True)
        _, info = env.reset(seed=1)
        for key in ('d', 'alpha', 'speed_kmh', 'progress', 'laps', 'collision_intensity'):
            assert key in info
    finally:
        env.close()


_ROLLOUT = """
import hashlib, numpy as np, gymnasium as gym, curla_sim
env = gym.make('CuRLA-Lap-v0', traffic=8)
for episode in range(2):
    rng = np.random.default_rng(0)
    h = hashlib.sha256()
    obs, _ = env.reset(seed=7)
    for _ in range(60):
        obs, *_ = env.step(rng.uniform([-0.3, 0.5], [0.3, 1.0]).astype(np.float32))
        h.update(obs['image'].tobytes()); h.update(obs['measurements'].tobytes())
    print(h.hexdigest())
env.close()
"""


def _digests():
    namespace = {}
    exec(_ROLLOUT.replace('print(', 'namespace.setdefault("out", []).append('),
         {'namespace': namespace})
    return namespace['out']


def test_same_seed_and_actions_are_bit_identical_across_resets_and_processes():
    # Two episodes with one seed and one action sequence, in this process and another.
    here = _digests()
    there = subprocess.run([sys.executable, '-c', _ROLLOUT], capture_output=True, text=True,
                           check=True).stdout.split()
    assert len(here) == 2 and here[0] == here[1]  # a second episode replays the first
    assert there == here  # and another process replays this one


def test_a_negative_pedal_brakes_only_when_the_sim_accepts_the_brake(world):
    assert Control.from_action((0.1, 0.6)) == Control(0.1, 0.6, 0.0)
    assert Control.from_action(np.array([-0.2, -0.25], np.float32)) == Control(
        np.float32(-0.2), 0.0, 0.25)

    def slowed(w, pedal):
        """Speed lost over 1 s with `pedal`, after 4 s at full throttle."""
        res = w.reset(EpisodeConfig())
        for _ in range(80):
            res = w.step(Control.from_action((0.0, 1.0)))
        before = res.status.speed_mps
        for _ in range(20):
            res = w.step(Control.from_action((0.0, pedal)))
        return before - res.status.speed_mps

    coast = slowed(world, 0.0)
    assert 0.2 < coast < 0.8  # drag, rolling resistance, engine braking: about 0.45 m/s^2
    assert slowed(world, -0.25) == pytest.approx(coast)  # use_brake off: the brake is ignored
    with World(SimConfig(use_brake=True)) as braking:
        assert slowed(braking, 0.0) == pytest.approx(coast)
        assert slowed(braking, -0.25) > 3.0 * coast  # a quarter of the brake: about 2 m/s^2
