"""`curla sim ...`: benchmark, snapshot and run the simulator."""

import argparse

from curla_sim.report import print_result
from curla_sim.track import DEFAULT_TRACK


def register(subparsers) -> None:
    """Add `curla sim` and its subcommands."""
    sim = subparsers.add_parser('sim', help='the PyBullet driving world')
    sub = sim.add_subparsers(dest='sim_command', metavar='SUBCOMMAND', required=True)

    bench = sub.add_parser('bench', help='steps/s of the Env vs the bare render (or via ROS)')
    bench.add_argument('--steps', type=int, default=1000, help='steps to time (default 1000)')
    bench.add_argument('--traffic', type=int, default=20, help='traffic cars (default 20)')
    bench.add_argument('--track', default=DEFAULT_TRACK, metavar='NAME|FILE',
                       help='registered track name or path to a .yaml track file '
                            '(default highway)')
    bench.add_argument('--ros', action='store_true',
                       help='lockstep through the sim node and a controller in another process')
    bench.add_argument('--json', action='store_true', help='print one JSON object')
    bench.set_defaults(handler=_bench)

    snap = sub.add_parser('snapshot', help='write the camera, segmentation and chase views')
    snap.add_argument('--out', default='docs/images', help='output folder (default docs/images)')
    snap.add_argument('--track', default=DEFAULT_TRACK, metavar='NAME|FILE',
                      help='registered track name or path to a .yaml track file '
                           '(default highway)')
    snap.add_argument('--traffic', type=int, default=20)
    snap.add_argument('--seconds', type=float, default=6.0,
                      help='drive this long with the scripted driver first (default 6)')
    snap.set_defaults(handler=_snapshot)

    node = sub.add_parser('node', help='run the sim node (ROS args after --ros-args)')
    node.add_argument('ros_args', nargs=argparse.REMAINDER)
    node.set_defaults(handler=_node)


def _bench(args) -> int:
    if args.ros:
        from curla_sim.ros.bench import bench_ros

        result = bench_ros(args.steps, args.traffic, args.track)
        target = 'ros_steps_per_s / inprocess_steps_per_s'
    else:
        from curla_sim.bench import bench_env

        result = bench_env(args.steps, args.traffic, args.track)
        target = 'env_steps_per_s / render_only_per_s'
    result['target_ratio'] = 0.8
    print_result(result, args.json)
    if not args.json:
        print(f'ratio = {target}; target >= 0.8')
    return 0


def _snapshot(args) -> int:
    from pathlib import Path

    import numpy as np
    from PIL import Image

    from curla_sim.driver import ScriptedDriver
    from curla_sim.types import EpisodeConfig
    from curla_sim.world import SegClass, SimConfig, World

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    with World(SimConfig(track=args.track, segmentation=True)) as world:
        res = world.reset(EpisodeConfig(traffic=args.traffic, seed=3))
        driver = ScriptedDriver(world.track, target_kmh=60.0)
        for _ in range(int(args.seconds / world.config.control_period)):
            res = world.step(driver.act(res.status))
        palette = np.zeros((256, 3), np.uint8)
        palette[[c.value for c in SegClass]] = [
            (200, 220, 255), (60, 130, 50), (90, 90, 95), (255, 255, 255), (230, 60, 60),
            (255, 0, 255),
        ]
        w, h = world.config.camera.width, world.config.camera.height
        files = {
            'camera.png': Image.fromarray(res.image),
            'camera_x4.png': Image.fromarray(res.image).resize((w * 4, h * 4), Image.NEAREST),
            'segmentation_x4.png': Image.fromarray(palette[res.segmentation]).resize(
                (w * 4, h * 4), Image.NEAREST),
            'chase.png': Image.fromarray(world.render_chase()),
        }
        for name, image in files.items():
            image.save(out / name)
            print(out / name)
    return 0


def _node(args) -> int:
    from curla_sim.ros.sim_node import main

    ros_args = [a for a in args.ros_args if a != '--']
    main(['curla_sim', *ros_args])
    return 0
