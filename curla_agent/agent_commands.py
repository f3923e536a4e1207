"""`curla agent ...` subcommands (registered from curla_agent/cli.py); heavy imports lazy."""

from curla_sim.report import print_result
from curla_sim.track import DEFAULT_TRACK


def register(subparsers) -> None:
    """Add `curla agent bench`."""
    agent = subparsers.add_parser('agent', help='PPO agent tools')
    sub = agent.add_subparsers(dest='agent_command', metavar='AGENT_COMMAND', required=True)
    bench = sub.add_parser(
        'bench', help='time act (batch 1, 1 thread) and one update of a 128-step rollout'
    )
    bench.add_argument('--json', action='store_true', help='print one JSON object')
    bench.add_argument('--repeats', type=int, default=7, help='updates timed (median)')
    bench.add_argument('--acts', type=int, default=2000, help='act calls timed (median)')
    bench.add_argument('--two-threads', action='store_true',
                       help='also time the update with 2 torch threads (only on an idle box:'
                            ' with other jobs running OpenMP contention slows it many times;'
                            ' bench/README.md)')
    bench.add_argument('--action-distribution', default='clipped', metavar='NAME',
                       help='PPOConfig.action_distribution of the timed policy: clipped '
                            '(default), squashed, linear or beta')
    bench.set_defaults(handler=_bench)
    export = sub.add_parser(
        'export', help="write a run's policy as a small float16 file (for --agent pretrained)",
        description=('Keep the acting networks of a checkpoint and what builds them; drop the '
                     'optimizer and counters. The file records the run, its curriculum agent '
                     'and the encoder weights it was trained on.'))
    export.add_argument('run', metavar='RUN_DIR', help='a run directory (runs/NAME)')
    export.add_argument('--checkpoint', metavar='FILE',
                        help='checkpoint (default RUN_DIR/checkpoints/agent.pt)')
    export.add_argument('--out', metavar='FILE',
                        help='policy file (default: the shipped pretrained_policy.pt)')
    export.add_argument('--note', default='', help='free text stored in the file (provenance)')
    export.set_defaults(handler=_export)


def _export(args) -> int:
    import hashlib
    from pathlib import Path

    import yaml

    from curla_agent.online import PRETRAINED_POLICY, export_policy
    from curla_agent.vae.weights_io import shipped_path

    run = Path(args.run)
    params = yaml.safe_load((run / 'params.yaml').read_text())
    trainer = params.get('curla_trainer', {}).get('ros__parameters', {})
    encoder = params.get('curla_encoder', {}).get('ros__parameters', {})
    target = encoder.get('target', 'segmentation')
    weights = Path(encoder.get('weights') or shipped_path(target))
    info = {'run': run.name, 'agent': trainer.get('agent', 'curla'),
            'track': trainer.get('track', DEFAULT_TRACK), 'seed': trainer.get('seed', 0),
            'encoder_target': target,
            'encoder_sha256': hashlib.sha256(weights.read_bytes()).hexdigest(),
            'note': args.note}
    checkpoint = Path(args.checkpoint) if args.checkpoint else run / 'checkpoints' / 'agent.pt'
    out = export_policy(checkpoint, Path(args.out) if args.out else PRETRAINED_POLICY, info)
    print(f'{out}: {out.stat().st_size / 1e6:.2f} MB, from {checkpoint}')
    return 0


def _bench(args) -> int:
    from curla_agent.bench import bench_ppo

    result = bench_ppo(acts=args.acts, repeats=args.repeats, two_threads=args.two_threads,
                       action_distribution=args.action_distribution)
    print_result(result, args.json)
    return 0
