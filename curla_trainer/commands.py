"""`curla` subcommands of curla_trainer, one `_register_<name>` function per command.

Registrars only add parsers and set `handler=`; heavy imports (matplotlib, torch, rclpy,
the recorder) happen inside the handlers so `curla --help` stays fast. Commands still to
come here: `train` and `graph` (the trainer side), `bag` (the recording side).
"""

import argparse


def register(subparsers) -> None:
    """Add curla_trainer's subcommands to the top-level `curla` parser."""
    _register_train(subparsers)
    _register_graph(subparsers)
    _register_plot(subparsers)
    _register_bag(subparsers)


# -- curla train -----------------------------------------------------------------------


def _register_train(subparsers) -> None:
    parser = subparsers.add_parser(
        'train', help='train an agent through its curriculum over the ROS 2 graph',
        description=(
            'Start the sim, encoder, agent and trainer nodes as separate processes talking '
            'over ROS 2 topics, run the curriculum, and leave runs/NAME/ (params, metrics.csv, '
            'TensorBoard, checkpoints, figures) and bags/NAME/ behind.'
        ),
    )
    parser.add_argument('--agent', choices=('curla', 'onefold', 'sca'), default=None,
                        help='curriculum agent (default from the params file: curla)')
    parser.add_argument('--run', metavar='NAME', help='run name (default AGENT-YYYYmmdd-HHMMSS)')
    parser.add_argument('--preset', choices=('paper', 'quick'), default=None,
                        help='paper (3,500 episodes) or quick (whole curriculum, < 15 min)')
    parser.add_argument('--seed', type=int, help='base seed of episodes and the agent')
    parser.add_argument('--episodes', type=int, help='training episodes (paper: 3,500)')
    parser.add_argument('--switch-episode', type=int, help='curriculum switch (paper: 1,500)')
    parser.add_argument('--eval-every', type=int, help='evaluate every K training episodes')
    parser.add_argument('--traffic', type=int, help='cars in the traffic stage (default 20)')
    parser.add_argument('--max-episode-steps', type=int, help='step cap per episode (0 = none)')
    parser.add_argument('--resume', metavar='RUN_DIR', help='continue runs/NAME where it stopped')
    parser.add_argument('--params', metavar='YAML', help='params file (default: the shipped one)')
    parser.add_argument('--no-bag', action='store_true', help='do not record a bag')
    parser.add_argument('--no-pin', action='store_true',
                        help='do not pin nodes to CPUs (default: the encoder gets its own)')
    parser.add_argument('--runs-dir', default='runs', help='where runs go (default runs)')
    parser.add_argument('--bags-dir', default='bags', help='where bags go (default bags)')
    parser.set_defaults(handler=_train)


def _train(args) -> int:
    import datetime
    import json
    from pathlib import Path

    from curla_trainer import launch
    from curla_trainer.errors import ConfigError

    overrides = {
        'agent': args.agent, 'seed': args.seed, 'train_episodes': args.episodes,
        'switch_episode': args.switch_episode, 'eval_every': args.eval_every,
        'traffic': args.traffic, 'max_episode_steps': args.max_episode_steps,
    }
    if args.resume:
        run_dir = Path(args.resume)
        if not (run_dir / 'trainer_state.json').exists():
            raise ConfigError(f'{run_dir} has no trainer_state.json (no checkpoint yet); '
                              'start it again without --resume')
        base = launch.load_yaml(run_dir / 'params.yaml')
        name = run_dir.name
        part = 1
        while (Path(args.bags_dir) / f'{name}.resume{part}').exists():
            part += 1
        bag_dir = Path(args.bags_dir) / f'{name}.resume{part}'
        preset = None
    else:
        agent = args.agent or 'curla'
        name = args.run or f'{agent}-{datetime.datetime.now():%Y%m%d-%H%M%S}'
        run_dir = Path(args.runs_dir) / name
        if (run_dir / 'metrics.csv').exists():
            raise ConfigError(f'{run_dir} already holds a run; use --resume {run_dir} or '
                              'another --run name')
        base = launch.load_yaml(args.params or launch.DEFAULT_PARAMS)
        bag_dir = Path(args.bags_dir) / name
        preset = args.preset
    if args.no_bag:
        bag_dir = None
    params = launch.resolve(base, preset, overrides, run_dir, bag_dir, bool(args.resume))
    trainer = params['curla_trainer']['ros__parameters']
    run_dir.mkdir(parents=True, exist_ok=True)
    (run_dir / 'config.json').write_text(json.dumps({
        'agent': trainer['agent'], 'run': name, 'preset': preset,
        'resumed': bool(args.resume), 'bag_dir': str(bag_dir) if bag_dir else None,
        'trainer': trainer,
    }, indent=2))
    print(f'curla train: {trainer["agent"]} for {trainer["train_episodes"]} episodes '
          f'(switch at {trainer["switch_episode"]}, eval every {trainer["eval_every"]}) '
          f'-> {run_dir}' + (f', bag {bag_dir}' if bag_dir else ''), flush=True)
    code = launch.run_graph(params, run_dir, pin=not args.no_pin)
    if (run_dir / 'metrics.csv').exists():
        from curla_trainer.plots import load_run, plot_runs

        try:
            figures = plot_runs([load_run(run_dir)], run_dir / 'figures')
            print(f'curla train: figures in {run_dir / "figures"} ({len(figures)} PNGs)')
        except Exception as exc:  # noqa: BLE001 - figures must not hide the run's result
            print(f'curla train: could not draw figures: {exc}')
    print(f'curla train: results in {run_dir}' + (f' and {bag_dir}' if bag_dir else ''))
    return code


# -- curla graph -----------------------------------------------------------------------


def _register_graph(subparsers) -> None:
    parser = subparsers.add_parser('graph', help='the four-node graph: benchmark')
    sub = parser.add_subparsers(dest='graph_command', metavar='SUBCOMMAND', required=True)
    bench = sub.add_parser('bench', help='lockstep steps/s: graph vs the same loop in-process')
    bench.add_argument('--steps', type=int, default=1000, help='steps to time (default 1000)')
    bench.add_argument('--traffic', type=int, default=0, help='traffic cars (default 0)')
    bench.add_argument('--track', default='highway')
    bench.add_argument('--weights', help='encoder weights (default: shipped segmentation)')
    bench.add_argument('--no-pin', action='store_true',
                       help="run the graph's nodes unpinned (default: curla train's CPU plan)")
    bench.add_argument('--json', action='store_true', help='print one JSON object')
    bench.set_defaults(handler=_graph_bench)


def _graph_bench(args) -> int:
    from curla_sim.report import print_result
    from curla_trainer.ros.graph_bench import bench_graph

    result = bench_graph(args.steps, args.track, args.traffic, weights=args.weights,
                         pin=not args.no_pin)
    print_result(result, args.json)
    return 0


# -- curla plot ------------------------------------------------------------------------


def _register_plot(subparsers) -> None:
    parser = subparsers.add_parser(
        'plot',
        help="the paper's figures from runs' metrics.csv",
        description=(
            "Draw the paper's four figures (training/evaluation distance in laps and average "
            'speed in km/h, EMA-smoothed as TensorBoard) plus collisions per km, overlaying '
            'the given runs with their agent names.'
        ),
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
    )
    parser.add_argument('runs', nargs='+', metavar='RUN_DIR', help='run directories (runs/NAME)')
    parser.add_argument(
        '--out', metavar='DIR', default=None,
        help='output directory (default: RUN_DIR/figures of the first run)',
    )
    parser.add_argument(
        '--smoothing', type=float, default=0.999, help='TensorBoard EMA weight (paper: 0.999)'
    )
    parser.set_defaults(handler=_plot)


def _plot(args) -> int:
    from pathlib import Path

    from curla_trainer.plots import load_run, plot_runs

    runs = [load_run(path) for path in args.runs]
    out = Path(args.out) if args.out else Path(args.runs[0]) / 'figures'
    written = plot_runs(runs, out, smoothing=args.smoothing)
    for path in written:
        print(path)
    return 0


# -- curla bag -------------------------------------------------------------------------


def _register_bag(subparsers) -> None:
    from curla_trainer.bag.cli import register as register_bag

    register_bag(subparsers)
