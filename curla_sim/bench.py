"""In-process simulator benchmark: env steps against the bare camera render, same run."""

import time

from curla_sim.driver import ScriptedDriver
from curla_sim.env import CuRLALapEnv
from curla_sim.track import DEFAULT_TRACK
from curla_sim.types import EpisodeConfig
from curla_sim.world import SimConfig, World


def bench_env(steps: int, traffic: int, track: str = DEFAULT_TRACK, rounds: int = 5,
              seed: int = 0) -> dict:
    """Time `steps` Env steps and `steps` bare renders, interleaved in `rounds` blocks.

    Interleaving puts both measurements under the same machine load, so their ratio
    means something on a shared, noisy box.
    """
    env = CuRLALapEnv(track=track, traffic=traffic, seed=seed)
    world = env.world
    driver = ScriptedDriver(world.track, target_kmh=60.0)
    env.reset(seed=seed)
    t_env = t_render = 0.0
    per_round = max(1, steps // rounds)
    for _ in range(rounds):
        t0 = time.perf_counter()
        for _ in range(per_round):
            _, _, terminated, _, _ = env.step(driver.act(world.last.status)[:2])
            if terminated:
                env.reset()
        t1 = time.perf_counter()
        for _ in range(per_round):
            world.render_camera_only()
        t2 = time.perf_counter()
        t_env += t1 - t0
        t_render += t2 - t1
    env.close()
    n = per_round * rounds
    env_rate, render_rate = n / t_env, n / t_render
    return {
        'steps': n, 'traffic': traffic, 'track': track,
        'env_steps_per_s': round(env_rate, 1), 'render_only_per_s': round(render_rate, 1),
        'ratio': round(env_rate / render_rate, 3),
    }


def inprocess_loop(world: World, steps: int, driver: ScriptedDriver) -> float:
    """Steps/s of the lockstep loop without ROS: world step + driver, as the graph does."""
    res = world.last
    t0 = time.perf_counter()
    for _ in range(steps):
        res = world.step(driver.act(res.status))
        if abs(res.status.d) > 3.0:
            res = world.reset(world.episode_config)
    return steps / (time.perf_counter() - t0)


def make_world(traffic: int, track: str = DEFAULT_TRACK) -> tuple[World, ScriptedDriver]:
    """A world reset with `traffic` cars and a 60 km/h lane follower for it."""
    world = World(SimConfig(track=track))
    world.reset(EpisodeConfig(traffic=traffic))
    return world, ScriptedDriver(world.track, target_kmh=60.0)
