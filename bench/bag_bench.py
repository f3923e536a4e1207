"""Bag recording/analysis throughput: python bench/bag_bench.py [--steps N] -> JSON.

Writes N lockstep steps the way the trainer records them (160x80 rgb8 camera every step,
status, reward, /clock, latent 64 floats), then times `analyze_bag` and `bag_info`.
"""

import argparse
import json
import tempfile
import time
from pathlib import Path

import numpy as np

from curla_sim.ros import topics
from curla_trainer.bag import BagWriter
from curla_trainer.bag.analyze import analyze_bag
from curla_trainer.bag.info import bag_info
from curla_trainer.bag.synthetic import clock, image, joint_state, latent


def main():
    parser = argparse.ArgumentParser()
    parser.add_argument('--steps', type=int, default=5000)
    parser.add_argument('--episode-steps', type=int, default=500)
    args = parser.parse_args()
    rng = np.random.default_rng(0)
    # a smooth road-like frame plus sensor noise: compresses like a render, not like noise
    yy, xx = np.mgrid[0:80, 0:160]
    base = np.stack([(xx + yy) % 256, (2 * yy) % 256, np.full_like(xx, 90)], -1).astype(np.uint8)
    frames = [np.clip(base.astype(int) + rng.integers(-2, 3, base.shape), 0, 255)
              .astype(np.uint8) for _ in range(16)]
    latent_type = 'sensor_msgs/msg/Image'
    status = {n: 0.0 for n in topics.STATUS_FIELDS}
    pre = []
    for k in range(args.steps):
        ns = 1_000_000_000 + k * 50_000_000
        ep, step = divmod(k, args.episode_steps)
        status.update(step=step, episode=ep, speed_kmh=40.0 + k % 7, laps=step * 0.001)
        reward = {'reward': 0.5, 'done': float(step == args.episode_steps - 1),
                  'episode': ep, 'step': step}
        latent_bytes = latent(ns, rng.normal(size=64).astype(np.float32))
        pre.append((ns, [(topics.CLOCK, clock(ns)), (topics.IMAGE, image(ns, frames[k % 16])),
                         (topics.STATUS, joint_state(ns, status)), (topics.LATENT, latent_bytes),
                         (topics.REWARD, joint_state(ns, reward))]))
    raw_bytes = sum(len(d) for _, msgs in pre for _, d in msgs)
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / 'bench'
        t0 = time.perf_counter()
        with BagWriter(path) as writer:
            for topic, type_name in ((topics.CLOCK, 'rosgraph_msgs/msg/Clock'),
                                     (topics.IMAGE, 'sensor_msgs/msg/Image'),
                                     (topics.STATUS, 'sensor_msgs/msg/JointState'),
                                     (topics.LATENT, latent_type),
                                     (topics.REWARD, 'sensor_msgs/msg/JointState')):
                writer.add_topic(topic, type_name)
            for ns, msgs in pre:
                for topic, data in msgs:
                    writer.write(topic, data, time.time_ns(), ns)
        write_s = time.perf_counter() - t0
        size = (path / 'bench_0.mcap').stat().st_size
        t0 = time.perf_counter()
        analyses, _ = analyze_bag(path)
        analyze_s = time.perf_counter() - t0
        t0 = time.perf_counter()
        bag_info(path)
        info_s = time.perf_counter() - t0
    print(json.dumps({
        'steps': args.steps,
        'messages': 5 * args.steps,
        'write_steps_per_s': round(args.steps / write_s),
        'write_mb_per_s': round(raw_bytes / write_s / 1e6, 1),
        'bytes_per_step_on_disk': round(size / args.steps),
        'compression_ratio': round(raw_bytes / size, 1),
        'analyze_steps_per_s': round(args.steps / analyze_s),
        'info_steps_per_s': round(args.steps / info_s),
        'episodes': len(analyses),
        'machine': '2-core CPU, no GPU, shared',
    }))


if __name__ == '__main__':
    main()
