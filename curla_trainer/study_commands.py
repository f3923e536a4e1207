"""`curla study run | report`: the three agents over seeds, beside the paper (`study.py`).

Registration only adds parsers; the handlers import the study core (and through it torch,
pybullet, matplotlib) when they run.
"""

import argparse


def _register_study(subparsers) -> None:
    """Add `curla study` and its subcommands."""
    parser = subparsers.add_parser(
        'study', help="SCA, One-Fold CL and CuRLA over seeds, beside the paper's figures",
        description=(
            'Train the three agents over seeds under one protocol (the same step budget, '
            "the switch at the paper's 1500/3500, evaluation every 10 training episodes "
            'with both evaluation actions, a final evaluation on four tracks) and tabulate '
            'and plot them from the study tree alone. See docs/results/study/README.md.'),
    )
    sub = parser.add_subparsers(dest='study_command', metavar='SUBCOMMAND', required=True)

    run = sub.add_parser(
        'run', help='train (or resume) one agent and seed in-process, evaluate, copy',
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
        description=(
            'Train one run in this process into RUNS_DIR/study-ARM-AGENT-sSEED/ (resumed '
            'from its last checkpoint when it has one), evaluate its last checkpoint, and '
            'copy metrics.csv, config.json, params.yaml and final_eval.json to '
            'OUT/ARM/AGENT/seedSEED/.'),
    )
    run.add_argument('--agent', required=True, choices=('sca', 'onefold', 'curla'))
    run.add_argument('--seed', required=True, type=int, help='seed of the episodes and agent')
    run.add_argument('--total-steps', required=True, type=int, metavar='N',
                     help='training budget in environment steps (the same for every run)')
    run.add_argument('--arm', default='paper', help='arm of the arms file')
    run.add_argument('--arms', metavar='YAML', default=None,
                     help='arms file (default: curla_trainer/config/arms.yaml)')
    run.add_argument('--runs-dir', default='runs', help='where the run directory goes')
    run.add_argument('--out', default='docs/results/study', help='the study tree')
    run.add_argument('--final-episodes', type=int, default=5,
                     help='final-evaluation episodes per block')
    run.add_argument('--final-max-steps', type=int, default=0,
                     help='step cap per final-evaluation episode (0 = none: 3 laps end it)')
    run.add_argument('--eval-every', type=int, default=10,
                     help='training episodes between evaluation rounds (paper: 10)')
    run.add_argument('--max-episode-steps', type=int, default=0,
                     help='step cap per training episode (0 = none)')
    run.set_defaults(handler=_run)

    report = sub.add_parser(
        'report', help='the table and figures of a study tree',
        description=(
            'Read DIR/ARM/AGENT/seedN/{metrics.csv,config.json,final_eval.json}, print the '
            "table (mean, 95 % bootstrap interval, IQM at >= 5 seeds, every seed; the "
            "paper's figures beside) and draw the figures as PNG."),
    )
    report.add_argument('dir', metavar='DIR', help='the study tree (docs/results/study)')
    report.add_argument('--out', metavar='DIR', help='figures directory (default DIR/figures)')
    report.add_argument('--markdown', metavar='FILE', help='also write the table here')
    report.add_argument('--json', metavar='FILE', help='also write the figures as JSON here')
    report.set_defaults(handler=_report)


def _run(args) -> int:
    from curla_trainer import study

    return study.run(args.agent, args.seed, args.total_steps, args.arm, args.runs_dir,
                     args.out, args.final_episodes, args.eval_every, args.max_episode_steps,
                     args.final_max_steps, args.arms,
                     echo=lambda line: print(line, flush=True))


def _report(args) -> int:
    from curla_trainer import study

    return study.report(args.dir, args.out, args.markdown, args.json)
