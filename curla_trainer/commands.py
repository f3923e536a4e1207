"""`curla` subcommands of curla_trainer, one `_register_<name>` function per command.

Registrars only add parsers and set `handler=`; heavy imports (matplotlib, torch, rclpy,
the recorder) happen inside the handlers so `curla --help` stays fast. Commands still to
come here: `train` and `graph` (the trainer side), `bag` (the recording side).
"""

import argparse

from curla_sim.track import DEFAULT_TRACK
from curla_trainer import launch
from curla_trainer.curriculum import StartPolicy
from curla_trainer.metrics import METRICS_FILE
from curla_trainer.study_commands import _register_study
from curla_trainer.trainer import STATE_FILE


def register(subparsers) -> None:
    """Add curla_trainer's subcommands to the top-level `curla` parser."""
    _register_train(subparsers)
    _register_worker(subparsers)
    _register_eval(subparsers)
    _register_drive(subparsers)
    _register_graph(subparsers)
    _register_plot(subparsers)
    _register_bag(subparsers)
    _register_study(subparsers)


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
    parser.add_argument('--preset', choices=tuple(launch.load_yaml(launch.PRESETS)), default=None,
                        help='paper (3,500 episodes) or quick (whole curriculum, < 15 min)')
    parser.add_argument('--ppo', choices=tuple(launch.ppo_presets()), default=None,
                        help="the agent's PPO: paper (Table 2, the default) or tuned (a "
                             'linear mean, orthogonal init, bound loss, gradient clipping, '
                             'averaged evaluation weights; docs/agent.md)')
    parser.add_argument('--seed', type=int, help='base seed of episodes and the agent')
    parser.add_argument('--episodes', type=int, help='training episodes (paper: 3,500)')
    parser.add_argument('--switch-episode', type=int, help='curriculum switch (paper: 1,500)')
    parser.add_argument('--eval-every', type=int, help='evaluate every K training episodes')
    parser.add_argument('--traffic', type=int, help='cars in the traffic stage (default 20)')
    parser.add_argument('--max-episode-steps', type=int, help='step cap per episode (0 = none)')
    parser.add_argument('--track', metavar='NAME|FILE',
                        help='training track: highway, oval, chicane or a track YAML file')
    parser.add_argument('--start-policy', choices=[p.value for p in StartPolicy],
                        help="where training episodes start: checkpoint (the reference's last "
                             '50 m checkpoint reached, the default) or lap_start '
                             '(docs/results/learning.md)')
    parser.add_argument('--total-steps', type=int, metavar='N',
                        help='budget of N environment steps instead of --episodes')
    switch = parser.add_mutually_exclusive_group()
    switch.add_argument('--switch-step', type=int, metavar='M',
                        help='with --total-steps: curriculum switch at step M')
    switch.add_argument('--switch-fraction', type=float, metavar='F',
                        help='with --total-steps: switch at F of the budget (paper: 1500/3500)')
    parser.add_argument('--eval-every-steps', type=int, metavar='S',
                        help='evaluate every S training steps (default: every --eval-every '
                             'episodes)')
    parser.add_argument('--in-process', action='store_true',
                        help='run the same cores in this process, without ROS or a bag '
                             '(faster; the same episodes as the graph)')
    parser.add_argument('--workers', type=int, metavar='N',
                        help="rollout workers: N sims feeding one learner (SB3's n_envs; "
                             'default 1): over the graph a sim and an encoder each (the bag '
                             'records every one), in-process stepped round-robin')
    parser.add_argument('--remote-workers', metavar='K1,K2',
                        help='of the --workers N, these (1 to N-1) run on other hosts: no '
                             'process of theirs starts here; their params file goes to '
                             'runs/NAME/worker_wK.yaml and the `curla worker` command to run '
                             'there is printed (docs/workers.md)')
    parser.add_argument('--compose', action='store_true',
                        help="run each worker's sim and encoder in one process and the agent "
                             'with the trainer in another, instead of one process a node '
                             '(fewer hops a step, faster; kept on --resume)')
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
        'track': args.track, 'total_steps': args.total_steps, 'switch_step': args.switch_step,
        'switch_fraction': args.switch_fraction, 'eval_every_steps': args.eval_every_steps,
        'workers': args.workers, 'start_policy': args.start_policy,
    }
    if args.workers is not None and args.workers < 1:
        raise ConfigError(f'--workers must be >= 1, got {args.workers}')
    if args.remote_workers is not None and args.in_process:
        raise ConfigError('--remote-workers runs workers on other hosts over ROS; '
                          '--in-process has no ROS graph')
    if args.compose and args.in_process:
        raise ConfigError("--compose groups the graph's nodes into processes; --in-process "
                          'has no ROS graph')
    if args.resume and args.ppo is not None:
        raise ConfigError('--resume continues a run with its own PPO settings; --ppo starts '
                          'a new run')
    if args.resume and any(v is not None for k, v in overrides.items()
                           if k not in ('train_episodes', 'total_steps', 'eval_every',
                                        'eval_every_steps')):
        raise ConfigError('--resume continues a run with its own parameters; only the budget '
                          '(--episodes, --total-steps) and the evaluation cadence may change')
    if args.resume:
        run_dir = Path(args.resume)
        if not (run_dir / STATE_FILE).exists():
            raise ConfigError(f'{run_dir} has no {STATE_FILE} (no checkpoint yet); '
                              'start it again without --resume')
        base = launch.load_yaml(run_dir / 'params.yaml')
        name = run_dir.name
        part = 1
        while (Path(args.bags_dir) / f'{name}.resume{part}').exists():
            part += 1
        bag_dir = Path(args.bags_dir) / f'{name}.resume{part}'
        preset = ppo = None
    else:
        agent = args.agent or 'curla'
        name = args.run or f'{agent}-{datetime.datetime.now():%Y%m%d-%H%M%S}'
        run_dir = Path(args.runs_dir) / name
        if (run_dir / METRICS_FILE).exists():
            raise ConfigError(f'{run_dir} already holds a run; use --resume {run_dir} or '
                              'another --run name')
        base = launch.load_yaml(args.params or launch.DEFAULT_PARAMS)
        bag_dir = Path(args.bags_dir) / name
        preset, ppo = args.preset, args.ppo
    if args.no_bag or args.in_process:
        bag_dir = None
    params = launch.resolve(base, preset, overrides, run_dir, bag_dir, bool(args.resume), ppo)
    if args.compose:
        launch.set_compose(params, True)
    if args.remote_workers is not None:  # where workers run: also on --resume
        from curla_sim.ros.topics import parse_workers

        try:
            remote = parse_workers(args.remote_workers, '--remote-workers')
        except ValueError as exc:
            raise ConfigError(str(exc)) from None
        launch.set_remote_workers(params, remote)
    else:
        launch.check_remote_workers(launch.run_remote_workers(params),
                                    launch.run_workers(params))
    trainer = params['curla_trainer']['ros__parameters']
    run_dir.mkdir(parents=True, exist_ok=True)
    (run_dir / 'config.json').write_text(json.dumps({
        'agent': trainer['agent'], 'run': name, 'preset': preset, 'ppo': ppo,
        'resumed': bool(args.resume), 'bag_dir': str(bag_dir) if bag_dir else None,
        'trainer': trainer,
    }, indent=2))
    print(f'curla train: {trainer["agent"]} for {launch.budget_text(trainer)} '
          f'-> {run_dir}' + (f', bag {bag_dir}' if bag_dir else '')
          + (' (in-process)' if args.in_process else '')
          + (f', {trainer["workers"]} workers' if trainer.get('workers', 1) > 1 else '')
          + (f' ({trainer["remote_workers"]} remote)' if trainer.get('remote_workers') else '')
          + (', nodes composed' if trainer.get('compose') and not args.in_process else ''),
          flush=True)
    if args.in_process:
        from curla_trainer.inprocess import train

        launch.write_params(params, run_dir)
        code = train(params, run_dir, resume=bool(args.resume),
                     echo=lambda line: print(line, flush=True))
    else:
        code = launch.run_graph(params, run_dir, pin=not args.no_pin)
    if (run_dir / METRICS_FILE).exists():
        from curla_trainer.plots import load_run, plot_runs

        try:
            figures = plot_runs([load_run(run_dir)], run_dir / 'figures')
            print(f'curla train: figures in {run_dir / "figures"} ({len(figures)} PNGs)')
        except Exception as exc:  # figures must not hide the run's result
            print(f'curla train: could not draw figures: {exc}')
    print(f'curla train: results in {run_dir}' + (f' and {bag_dir}' if bag_dir else ''))
    return code


# -- curla worker ----------------------------------------------------------------------


WORKER_HELP = """\
Start worker /wK's sim and encoder nodes here, in the foreground, as
`curla train --workers N --remote-workers K` expects them on another host, until
Ctrl-C or SIGTERM (both nodes stop; exit 128 + the signal). Nothing is restarted:
if one node dies the other is stopped (exit 1), and the run goes on without this
worker until it is started again (it then rejoins).

The host needs only the curla package installed, and:
  ROS_DOMAIN_ID    the run's domain (in the command `curla train` printed)
  discovery        ROS_AUTOMATIC_DISCOVERY_RANGE=SUBNET, or ROS_STATIC_PEERS=<the
                   trainer's host>, set for the run too (unset, both default to
                   LOCALHOST: this host only)
  --params FILE    runs/NAME/worker_wK.yaml, which `curla train` wrote (the sim's
                   track and camera, the encoder's settings); without it the shipped
                   curla.yaml. The encoder weights default to the shipped ones; a
                   track or weights file the params name must exist here, same path.
See docs/workers.md."""


def _register_worker(subparsers) -> None:
    parser = subparsers.add_parser(
        'worker', help='run one rollout worker (sim + encoder) of a `curla train` run here',
        formatter_class=argparse.RawDescriptionHelpFormatter,
        description=WORKER_HELP,
    )
    parser.add_argument('--namespace', required=True, metavar='/wK',
                        help='the worker: /w1, /w2, ... (worker 0 runs with the trainer)')
    parser.add_argument('--params', metavar='FILE',
                        help="params file (the run's worker_wK.yaml; default: the shipped one)")
    parser.add_argument('--out', metavar='DIR',
                        help='where its params and node logs go (default curla-worker-wK)')
    parser.add_argument('--no-pin', action='store_true',
                        help='do not pin the nodes to CPUs (default: the encoder gets its own)')
    parser.add_argument('--compose', action='store_true',
                        help='run the sim and the encoder in one process (as curla train '
                             '--compose does)')
    parser.set_defaults(handler=_worker)


def _worker(args) -> int:
    from pathlib import Path

    from curla_trainer import launch

    namespace = launch.worker_namespace_of(args.namespace)
    params = launch.load_yaml(args.params or launch.DEFAULT_PARAMS)
    out = Path(args.out or f'curla-worker-{namespace.strip("/")}')
    return launch.run_worker(namespace, params, out, pin=not args.no_pin, compose=args.compose)


# -- curla eval / curla drive ---------------------------------------------------------


def _agent_arguments(parser, laps: float, episodes: int) -> None:
    parser.add_argument('--agent', required=True, metavar='pretrained|RUN_DIR',
                        help="'pretrained' (the shipped policy) or a run directory")
    parser.add_argument('--checkpoint', metavar='FILE',
                        help='checkpoint or policy file (default: RUN_DIR/checkpoints/agent.pt)')
    parser.add_argument('--episodes', type=int, default=episodes,
                        help=f'episodes (default {episodes})')
    parser.add_argument('--track', metavar='NAME|FILE',
                        help="track name or YAML file (default: the agent's training track)")
    parser.add_argument('--traffic', type=int, default=0, help='traffic cars (default 0)')
    parser.add_argument('--laps', type=float, default=laps,
                        help=f'laps that end an episode (default {laps:g})')
    parser.add_argument('--action', choices=('expected', 'mean'), default='expected',
                        help="expected: E[clip(a)] (default); mean: the paper's clip(mean)")
    parser.add_argument('--seed', type=int, default=0,
                        help='seed of episode 0 (traffic placement), +1 per episode')
    parser.add_argument('--max-episode-steps', type=int, default=0,
                        help='step cap per episode (0 = none)')
    parser.add_argument('--json', action='store_true', help='print one JSON object at the end')


def _register_eval(subparsers) -> None:
    parser = subparsers.add_parser(
        'eval', help='evaluate an agent in-process: deterministic, from the lap start',
        description=(
            'Run N deterministic episodes from the lap start with the episode rules of the '
            'trainer (3 laps, |d| > 3 m, 5 s stopped), in this process on the same cores as '
            'the graph (`curla drive` runs the same episodes through it). Prints a line per '
            'episode and a summary.'),
    )
    _agent_arguments(parser, laps=3.0, episodes=5)
    parser.add_argument('--out', metavar='FILE', help='also write the JSON summary here')
    parser.set_defaults(handler=_eval)


def _eval(args) -> int:
    import json
    import sys
    from pathlib import Path

    from curla_trainer import evaluate

    try:
        source = evaluate.resolve_agent(args.agent, args.checkpoint)
        evaluate.eval_params(source, args.episodes, args.track, args.traffic, args.action)
    except Exception as exc:  # a bad --agent or --track is a usage error: 2
        return _usage_error('eval', exc)
    echo = (lambda line: print(line, file=sys.stderr, flush=True)) if args.json else print
    records = evaluate.evaluate(source, args.episodes, args.track, args.traffic, args.action,
                                args.seed, args.laps, args.max_episode_steps, echo=echo)
    summary = evaluate.summarize(records, **_context(args, source))
    if args.out:
        evaluate.write_summary(summary, Path(args.out))
    print(json.dumps(summary) if args.json else 'curla eval: ' + evaluate.summary_text(summary))
    return 0


def _context(args, source) -> dict:
    from curla_trainer.launch import node_params

    track = args.track or node_params(source.params, 'curla_trainer').get('track', DEFAULT_TRACK)
    return {'agent': source.label, 'policy_file': str(source.policy_file),
            'curriculum_agent': source.agent, 'track': track,
            'traffic': args.traffic, 'action': args.action, 'seed': args.seed,
            'laps_to_finish': args.laps}


def _usage_error(command: str, exc: Exception) -> int:
    import sys

    from curla_trainer.cli import is_project_error

    if not is_project_error(exc):
        raise exc
    print(f'curla {command}: error: {exc}', file=sys.stderr)
    return 2


def _register_drive(subparsers) -> None:
    parser = subparsers.add_parser(
        'drive', help='drive an agent through the four-node graph, recording a bag',
        description=(
            'The same deterministic evaluation as `curla eval`, through the sim, encoder, '
            'agent and trainer nodes in lockstep, recording a rosbag2 MCAP bag.'),
    )
    _agent_arguments(parser, laps=1.0, episodes=1)
    parser.add_argument('--bag', metavar='DIR', help='bag directory (default bags/drive-TIME)')
    parser.add_argument('--no-bag', action='store_true', help='do not record a bag')
    parser.add_argument('--gif', metavar='FILE', nargs='?', const='',
                        help='write a chase-view clip of episode 0 (default FILE: '
                             'RUN_DIR/drive.gif)')
    parser.add_argument('--gif-seconds', type=float, default=20.0,
                        help='sim seconds of the clip (default 20)')
    parser.add_argument('--gif-start', type=float, default=0.0,
                        help='sim seconds into episode 0 where the clip starts (default 0)')
    parser.add_argument('--out', metavar='DIR', help='run directory (default runs/drive-TIME)')
    parser.add_argument('--no-pin', action='store_true', help='do not pin nodes to CPUs')
    parser.set_defaults(handler=_drive)


def _drive(args) -> int:
    import datetime
    import json
    import sys
    from pathlib import Path

    from curla_trainer import evaluate, launch
    from curla_trainer.errors import ConfigError
    from curla_trainer.metrics import read_records

    try:
        source = evaluate.resolve_agent(args.agent, args.checkpoint)
        params = evaluate.eval_params(source, args.episodes, args.track, args.traffic,
                                      args.action, args.seed, args.laps,
                                      args.max_episode_steps)
    except Exception as exc:  # a bad --agent is a usage error: exit 2
        return _usage_error('drive', exc)
    name = f'drive-{datetime.datetime.now():%Y%m%d-%H%M%S}'
    run_dir = Path(args.out) if args.out else Path('runs') / name
    if (run_dir / METRICS_FILE).exists():
        return _usage_error('drive', ConfigError(f'{run_dir} already holds a run'))
    bag_dir = None if args.no_bag else Path(args.bag) if args.bag else Path('bags') / name
    gif = None if args.gif is None else Path(args.gif or run_dir / 'drive.gif')
    if gif and bag_dir is None:
        return _usage_error('drive', ConfigError('--gif needs the bag; drop --no-bag'))
    launch.node_params(params, 'curla_trainer')['run_dir'] = str(run_dir)
    launch.set_bag(params, bag_dir)
    launch.node_params(params, launch.RECORDER[0]).update(camera_every_eval=1,
                                                          record_chase=bool(gif))
    if gif:
        launch.node_params(params, 'curla_sim').update(publish_chase=True, chase_width=320,
                                                       chase_height=180)
    echo = (lambda line: print(line, file=sys.stderr, flush=True)) if args.json else print
    echo(f'curla drive: {source.label} ({source.policy_file}) for {args.episodes} episode(s) '
         f'of {args.laps:g} lap(s) -> {run_dir}' + (f', bag {bag_dir}' if bag_dir else ''))
    code = launch.run_graph(params, run_dir, pin=not args.no_pin,
                            echo=lambda line: launch.progress_filter(line) and echo(line.rstrip()))
    if code != 0 or not (run_dir / METRICS_FILE).exists():
        echo(f'curla drive: the graph exited with {code}; see {run_dir / "logs"}')
        return code or 1
    summary = evaluate.summarize(read_records(run_dir / METRICS_FILE),
                                 **_context(args, source), bag=str(bag_dir) if bag_dir else None)
    evaluate.write_summary(summary, run_dir / 'summary.json')
    if gif:
        from curla_trainer.bag.export import export_episode

        result = export_episode(bag_dir, 0, gif, scale=1, chase_only=True,
                                max_seconds=args.gif_seconds, stride=2,
                                start_seconds=args.gif_start)
        summary['gif'] = str(result.path)
        echo(f'curla drive: {result.frames} frames at {result.fps:.0f} fps in {result.path}')
    print(json.dumps(summary) if args.json else 'curla drive: ' + evaluate.summary_text(summary))
    if not args.json:
        print(f'curla drive: results in {run_dir}' + (f', bag {bag_dir}' if bag_dir else ''))
    return 0


# -- curla graph -----------------------------------------------------------------------


def _register_graph(subparsers) -> None:
    parser = subparsers.add_parser('graph', help='the four-node graph: benchmark')
    sub = parser.add_subparsers(dest='graph_command', metavar='SUBCOMMAND', required=True)
    bench = sub.add_parser('bench', help='lockstep steps/s: graph vs the same loop in-process')
    bench.add_argument('--steps', type=int, default=1000, help='steps to time (default 1000)')
    bench.add_argument('--traffic', type=int, default=0, help='traffic cars (default 0)')
    bench.add_argument('--track', default=DEFAULT_TRACK)
    bench.add_argument('--weights', help='encoder weights (default: shipped segmentation)')
    bench.add_argument('--no-pin', action='store_true',
                       help="run the graph's nodes unpinned (default: curla train's CPU plan)")
    bench.add_argument('--train', action='store_true',
                       help='time the training graph (learning, bag, TensorBoard) against '
                            'the bare graph instead of the in-process loop')
    bench.add_argument('--train-parts', action='store_true',
                       help='as --train, adding the parts of training one at a time (PPO '
                            'updates, run files, TensorBoard, the bag): what each costs')
    bench.add_argument('--rounds', type=int, default=1,
                       help='with --train: time the training graph this many times, each '
                            'between two bare runs; train_ratio is the median (default 1)')
    bench.add_argument('--workers', type=int, default=1,
                       help='N > 1: time the bare graph of N rollout workers (a sim and an '
                            'encoder each, no learning) against that of one, one - N - one; '
                            'workers_speedup is their ratio (default 1: graph vs in-process)')
    bench.add_argument('--compose', action='store_true',
                       help="time the graph as `curla train --compose` runs it (a worker's "
                            'sim and encoder in one process, the agent and trainer in another)')
    bench.add_argument('--json', action='store_true', help='print one JSON object')
    bench.set_defaults(handler=_graph_bench)


def _graph_bench(args) -> int:
    from curla_trainer.errors import ConfigError

    if args.rounds < 1:
        raise ConfigError(f'--rounds {args.rounds}: give 1 or more')
    if args.workers < 1:
        raise ConfigError(f'--workers {args.workers}: give 1 or more')
    if args.workers > 1 and (args.train or args.train_parts):
        raise ConfigError('--workers times the bare graph of N workers against one; it does '
                          'not combine with --train or --train-parts')
    from curla_sim.report import print_result
    from curla_trainer.ros.bench import bench_graph

    result = bench_graph(args.steps, args.track, args.traffic, weights=args.weights,
                         pin=not args.no_pin, train=args.train, parts=args.train_parts,
                         rounds=args.rounds, workers=args.workers, compose=args.compose)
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
