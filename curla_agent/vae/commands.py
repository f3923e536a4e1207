"""`curla vae ...` subcommands: collect, train, eval, bench, export, rebuild.

Registration only builds parsers; torch, pybullet and rclpy are imported in the handlers.
"""

import json
import os
import time
from pathlib import Path

from curla_sim.report import print_result
from curla_sim.track import DEFAULT_TRACK

TARGETS = ('rgb', 'segmentation')
REPO_ROOT = Path(__file__).resolve().parents[2]


def register(subparsers) -> None:
    """Add `curla vae` and its subcommands."""
    vae = subparsers.add_parser('vae', help='VAE dataset, training, evaluation, benchmark')
    sub = vae.add_subparsers(dest='vae_command', metavar='VAE_COMMAND')
    vae.set_defaults(handler=lambda args: (vae.print_help(), 2)[1])

    p = sub.add_parser('collect', help='drive the sim with a scripted driver, save frames')
    _collect_args(p)
    p.add_argument('--out', type=Path, required=True, help='dataset directory (resumable)')
    p.set_defaults(handler=_collect)

    p = sub.add_parser('train', help='train the VAE (Table 1) with early stopping; resumable')
    p.add_argument('--data', type=Path, required=True, help='dataset directory')
    p.add_argument('--out', type=Path, required=True, help='run directory (resumes if present)')
    _train_args(p)
    p.set_defaults(handler=_train)

    p = sub.add_parser('eval', help='validation figures (+ PNG grid and traversals)')
    p.add_argument('--weights', type=Path, help='encoder .pt (decoder .pt next to it); '
                   'default: the shipped weights of --target')
    p.add_argument('--target', choices=TARGETS, default='segmentation')
    p.add_argument('--data', type=Path, required=True, help='dataset directory')
    p.add_argument('--split', default='val', choices=('train', 'val'))
    p.add_argument('--out', type=Path, help='write the PNG grid and traversals here')
    p.add_argument('--json', action='store_true', help='print one JSON object')
    p.set_defaults(handler=_eval)

    p = sub.add_parser('bench', help='batch-1 encode latency incl. ROS message conversion')
    p.add_argument('--weights', type=Path, help='encoder .pt; default: shipped --target')
    p.add_argument('--target', choices=TARGETS, default='segmentation')
    p.add_argument('--iterations', type=int, default=1000)
    p.add_argument('--threads', type=int, nargs='+', default=None,
                   help='thread counts to time (default: 1, as the encoder node runs, '
                        'and 2 when this machine has 2 CPUs or more); the headline figures '
                        'are the fastest')
    p.add_argument('--backend', choices=('onnxruntime', 'torch'), default='onnxruntime',
                   help='what runs the network (default onnxruntime, as the encoder node)')
    p.add_argument('--json', action='store_true', help='print one JSON object')
    p.set_defaults(handler=_bench)

    p = sub.add_parser('export', help="a training run's best epoch as the shipped weights, "
                       'with its figures and pictures')
    p.add_argument('--run', type=Path, required=True, help='run directory of `vae train`')
    p.add_argument('--data', type=Path, default=REPO_ROOT / 'data' / 'vae' / 'dataset',
                   help='dataset whose validation split the figures use')
    p.add_argument('--weights-out', type=Path, default=None,
                   help='default: curla_agent/vae/weights (the shipped files)')
    p.add_argument('--docs', type=Path, default=REPO_ROOT / 'docs',
                   help="vae_eval.json (this target's entry) here, the PNGs into DOCS/images")
    p.add_argument('--json', action='store_true', help='print one JSON object')
    p.set_defaults(handler=_export)

    p = sub.add_parser('rebuild', help='collect + train both targets + export shipped weights')
    _collect_args(p)
    p.add_argument('--data', type=Path, default=REPO_ROOT / 'data' / 'vae' / 'dataset')
    p.add_argument('--runs', type=Path, default=REPO_ROOT / 'runs' / 'vae')
    p.add_argument('--targets', nargs='+', choices=TARGETS, default=list(TARGETS))
    p.add_argument('--weights-out', type=Path, default=None,
                   help='default: curla_agent/vae/weights (the shipped files)')
    p.add_argument('--docs', type=Path, default=REPO_ROOT / 'docs',
                   help='eval JSON goes here, the PNGs into DOCS/images')
    _train_args(p, with_target=False)
    p.set_defaults(handler=_rebuild)


def _collect_args(p) -> None:
    p.add_argument('--images', type=int, default=10_000, help='total frames (paper: 10,000)')
    p.add_argument('--val-images', type=int, default=None, help='default: 10%% of --images')
    p.add_argument('--track', default=DEFAULT_TRACK)
    p.add_argument('--traffic', type=int, default=10, help='max cars in traffic episodes')
    p.add_argument('--seed', type=int, default=0)
    p.add_argument('--every', type=int, default=4, help='control steps between kept frames')


def _train_args(p, with_target: bool = True) -> None:
    if with_target:
        p.add_argument('--target', choices=TARGETS, default='rgb')
    p.add_argument('--epochs', type=int, default=None, help='epoch cap (default: config)')
    p.add_argument('--patience', type=int, default=None)
    p.add_argument('--threads', type=int, default=2)
    p.add_argument('--train-seed', type=int, default=0)
    p.add_argument('--no-progress', action='store_true')


def _collect_config(args):
    from curla_agent.vae.collect import CollectConfig

    val = args.val_images if args.val_images is not None else max(1, args.images // 10)
    return CollectConfig(images=args.images, val_images=val, track=args.track,
                         max_traffic=args.traffic, seed=args.seed, every=args.every)


def _vae_config(args, target: str):
    from curla_agent.vae import data
    from curla_agent.vae.config import VAEConfig

    values = {'target': target, 'num_threads': args.threads, 'seed': args.train_seed}
    if args.epochs is not None:
        values['max_epochs'] = args.epochs
    if args.patience is not None:
        values['patience'] = args.patience
    meta = data.read_meta(args.data)
    if 'num_classes' in meta:
        values['num_classes'] = int(meta['num_classes'])
    values['image_height'], values['image_width'] = int(meta['height']), int(meta['width'])
    return VAEConfig(**values)


def _collect(args) -> int:
    from curla_agent.vae.collect import collect

    t0 = time.monotonic()
    meta = collect(_collect_config(args), args.out)
    print(json.dumps({'out': str(args.out), 'splits': meta['splits'],
                      'seconds': round(time.monotonic() - t0, 1)}))
    return 0


def _train_one(args, target: str, out: Path) -> dict:
    import torch

    from curla_agent.vae import data, weights_io
    from curla_agent.vae.evaluate import evaluate
    from curla_agent.vae.model import VAE
    from curla_agent.vae.train import train

    cfg = _vae_config(args, target)
    t0 = time.monotonic()
    result = train(cfg, args.data, out, progress=not args.no_progress)
    model = VAE(cfg)
    model.load_state_dict(torch.load(out / 'best.pt', weights_only=True))
    figures = evaluate(model.eval(), data.load_split(args.data, 'val'), cfg)
    figures.update(epochs=result.epochs, best_epoch=result.best_epoch,
                   stopped_early=result.stopped_early, train_seconds=time.monotonic() - t0)
    paths = weights_io.export(model, out / 'weights', figures)
    return {'target': target, 'run': str(out), **figures,
            'weights': {k: str(v) for k, v in paths.items()}}


def _train(args) -> int:
    print(json.dumps(_train_one(args, args.target, args.out), indent=2))
    return 0


def _load_model(args):
    from curla_agent.vae import weights_io

    if args.weights is None:
        return weights_io.load_vae(args.target)
    decoder = Path(str(args.weights).replace('_encoder.pt', '_decoder.pt'))
    return weights_io.load_vae(args.target, args.weights, decoder)


def _eval_model(model, data_dir: Path, split_name: str, out: Path | None) -> dict:
    from curla_agent.vae import data
    from curla_agent.vae.evaluate import evaluate, save_reconstruction_grid, save_traversals

    split = data.load_split(data_dir, split_name)
    figures = evaluate(model, split, model.cfg)
    if out is not None:
        name = model.cfg.target.value
        figures['grid_png'] = str(save_reconstruction_grid(
            model, split, model.cfg, Path(out) / f'vae_{name}_reconstructions.png'))
        figures['traversals_png'] = str(save_traversals(
            model, split, model.cfg, Path(out) / f'vae_{name}_traversals.png'))
    return figures


def _eval(args) -> int:
    import torch

    torch.set_num_threads(2)
    figures = _eval_model(_load_model(args), args.data, args.split, args.out)
    print_result(figures, args.json)
    return 0


def _bench(args) -> int:
    import os

    from curla_agent.ros.bench import bench_encode
    from curla_agent.vae.encoder import load_encoder

    cpus = len(os.sched_getaffinity(0))
    counts = args.threads or sorted({1, min(2, cpus)})
    if min(counts) < 1:
        raise SystemExit(f'--threads must be >= 1, got {counts}')
    by_threads = {}
    for threads in counts:
        encoder = load_encoder(args.target, args.weights, threads=threads,
                               backend=args.backend)
        by_threads[threads] = bench_encode(encoder, args.iterations)
    best = min(by_threads, key=lambda n: by_threads[n]['encode_ms_p50'])
    figures = {**by_threads[best], 'threads': best,
               'by_threads': {str(n): {k: round(v, 3) for k, v in f.items()}
                              for n, f in by_threads.items()},
               'target': encoder.cfg.target.value, 'backend': encoder.backend.value,
               'target_p50_ms': 2.0, 'cpus': cpus}
    print_result(figures, args.json)
    return 0


def ship_run(run: Path, data_dir: Path, weights_out: Path | None, docs: Path) -> dict:
    """Export `run`'s best epoch as float16 weights, evaluate those, draw their pictures.

    Writes `{target}_encoder.pt` / `_decoder.pt` into weights_out (default: the shipped
    files), the PNGs into docs/images, and this target's entry of docs/vae_eval.json (the
    other entries are kept). Returns that entry.
    """
    import torch

    from curla_agent.vae import weights_io
    from curla_agent.vae.config import VAEConfig
    from curla_agent.vae.model import VAE

    run = Path(run)
    if not (run / 'best.pt').is_file():
        raise weights_io.WeightsError(f'{run} has no best.pt: not a `curla vae train` run, or '
                                      'no epoch has finished yet')
    cfg = VAEConfig.from_dict(json.loads((run / 'config.json').read_text()))
    state = torch.load(run / 'checkpoint.pt', map_location='cpu', weights_only=True)
    model = VAE(cfg)
    model.load_state_dict(torch.load(run / 'best.pt', map_location='cpu', weights_only=True))
    counters = {'epochs': int(state['epoch']), 'best_epoch': int(state['best_epoch']),
                'stopped_early': int(state['bad_epochs']) >= cfg.patience}
    paths = weights_io.export(model.eval(), weights_out or weights_io.WEIGHTS_DIR, counters)
    # Figures of the shipped (float16) weights, and the pictures of them.
    shipped = weights_io.load_vae(cfg.target, paths['encoder'], paths['decoder'])
    figures = _eval_model(shipped, data_dir, 'val', Path(docs) / 'images')
    for key in ('grid_png', 'traversals_png'):
        figures[key] = os.path.relpath(figures[key], REPO_ROOT)
    figures.update(counters, run=str(run),
                   val_loss_by_epoch=[round(h['val_loss'], 1) for h in state['history']])
    _update_report(Path(docs), {cfg.target.value: figures})
    return figures


def _update_report(docs: Path, entries: dict) -> dict:
    path = docs / 'vae_eval.json'
    report = json.loads(path.read_text()) if path.exists() else {}
    report.update(entries)
    docs.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(report, indent=2) + '\n')
    return report


def _export(args) -> int:
    print_result(ship_run(args.run, args.data, args.weights_out, args.docs), args.json)
    return 0


def _rebuild(args) -> int:
    from curla_agent.vae.collect import collect
    from curla_agent.vae.train import train

    t0 = time.monotonic()
    collect(_collect_config(args), args.data, progress=not args.no_progress)
    entries = {'timings': {'collect_seconds': round(time.monotonic() - t0, 1)}}
    for target in args.targets:
        # train() alone: ship_run evaluates and exports the best epoch (_train_one would
        # do both a second time).
        t0 = time.monotonic()
        train(_vae_config(args, target), args.data, args.runs / target,
              progress=not args.no_progress)
        train_seconds = round(time.monotonic() - t0, 1)
        entries[target] = ship_run(args.runs / target, args.data, args.weights_out, args.docs)
        entries[target]['train_seconds'] = train_seconds
    print(json.dumps(_update_report(args.docs, entries), indent=2))
    return 0
