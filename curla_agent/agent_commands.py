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
                            ' with other jobs running OpenMP contention makes it 10-50x slower)')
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


def _time_updates(learner, obs_dim: int, repeats: int, rng) -> list[float]:
    import time

    out = []
    for _ in range(repeats + 1):  # the first update warms up
        for t in range(learner.config.horizon):
            obs = rng.standard_normal(obs_dim).astype('float32')
            act = learner.act(obs)
            learner.add(obs, act.raw_action, act.log_prob, act.value, 1.0, done=(t == 99))
        start = time.perf_counter()
        learner.update(obs)
        out.append((time.perf_counter() - start) * 1e3)
    return out[1:]


def _bench(args) -> int:
    import os
    import platform
    import statistics
    import time

    import numpy as np
    import torch

    from curla_agent.ppo import PPOConfig, PPOLearner

    config = PPOConfig()
    rng = np.random.default_rng(0)
    torch.set_num_threads(1)
    learner = PPOLearner(config)
    obs = rng.standard_normal(config.obs_dim).astype(np.float32)
    for _ in range(100):
        learner.act(obs)
    acts = []
    for _ in range(args.acts):
        start = time.perf_counter()
        learner.act(obs)
        acts.append((time.perf_counter() - start) * 1e3)
    update_1 = _time_updates(learner, config.obs_dim, args.repeats, rng)
    update_2 = None
    if args.two_threads:
        torch.set_num_threads(2)
        update_2 = _time_updates(learner, config.obs_dim, args.repeats, rng)
        torch.set_num_threads(1)
    result = {
        'act_ms_p50': round(statistics.median(acts), 4),
        'act_ms_p90': round(float(np.percentile(acts, 90)), 4),
        'update_ms': round(statistics.median(update_1), 2),
        'update_ms_2threads': round(statistics.median(update_2), 2) if update_2 else None,
        'load_avg_1min': round(os.getloadavg()[0], 2),
        'targets': {'act_ms': 0.5, 'update_ms': 50.0},
        'config': {'horizon': config.horizon, 'batch_size': config.batch_size,
                   'epochs': config.epochs, 'pi_hidden': config.pi_hidden,
                   'vf_hidden': config.vf_hidden, 'obs_dim': config.obs_dim},
        'machine': {'cpus': os.cpu_count(), 'processor': platform.processor() or
                    platform.machine(), 'torch': torch.__version__},
    }
    print_result(result, args.json)
    return 0
