"""`curla bag info | analyze | export | play`: replay and analyse a run from its bag.

Only argparse here at import time; every handler imports what it needs.
"""

import sys
import warnings

from curla_sim.track import DEFAULT_TRACK


def register(subparsers) -> None:
    """Add `curla bag ...` to the top-level parser."""
    bag = subparsers.add_parser(
        'bag', help='inspect, analyse, export and replay recorded runs (rosbag2 MCAP)',
        description='Inspect, analyse, export and replay a run from its bag (bags/NAME).')
    sub = bag.add_subparsers(dest='bag_command', metavar='BAG_COMMAND')
    bag.set_defaults(handler=lambda args: (bag.print_help(), 2)[1])

    p = sub.add_parser('info', help='topics, types, counts, time span, episodes, size')
    p.add_argument('bag', help='bag directory (metadata.yaml + .mcap) or a .mcap file')
    p.add_argument('--json', action='store_true', help='print JSON instead of text')
    p.set_defaults(handler=_info)

    p = sub.add_parser('analyze', help='recompute per-episode metrics from the bag alone')
    p.add_argument('bag')
    p.add_argument('--json', action='store_true', help='print the records as JSON')
    p.add_argument('--out', metavar='DIR',
                   help='write bag_metrics.csv and PNGs (trajectory, timelines) here')
    p.add_argument('--episode', type=int, action='append', metavar='N',
                   help='episodes to plot (repeatable; default: the last training and the '
                        'last evaluation episode)')
    p.add_argument('--track', help="track layout for the map (default: the summary's "
                                   '"track", else highway)')
    p.add_argument('--compare', metavar='METRICS_CSV',
                   help='check the records against a live metrics.csv; exit 1 on a mismatch')
    p.set_defaults(handler=_analyze)

    p = sub.add_parser('export', help="write an episode's camera stream as .mp4 or .gif")
    p.add_argument('bag')
    p.add_argument('--episode', type=int, required=True, metavar='N')
    p.add_argument('--out', required=True, metavar='FILE', help='FILE.gif or FILE.mp4')
    p.add_argument('--fps', type=float, default=0.0,
                   help='frames per second (default: real time from the stamps)')
    p.add_argument('--scale', type=int, default=3, help='integer upscale of the frames')
    p.add_argument('--no-overlay', action='store_true', help='frames without the text')
    p.add_argument('--worker', type=int, default=None, metavar='K',
                   help='a bag of several workers: the episode of worker K (needed only '
                        'where two workers have the same number: runs that ended mid-episode)')
    p.set_defaults(handler=_export)

    p = sub.add_parser('play', help='re-publish the bag over ROS 2 with its timing and /clock')
    p.add_argument('bag')
    p.add_argument('--rate', type=float, default=1.0, help='time scale (2 = twice as fast)')
    p.add_argument('--topics', nargs='+', metavar='T', help='only these topics')
    p.add_argument('--start', type=float, default=None, metavar='S',
                   help='start at S seconds of sim time from the bag start')
    p.add_argument('--end', type=float, default=None, metavar='E',
                   help='stop at E seconds of sim time from the bag start')
    p.add_argument('--loop', action='store_true', help='play again from the start at the end')
    p.add_argument('--no-clock', action='store_true', help='do not publish /clock')
    p.add_argument('--wall-timing', action='store_true',
                   help='pace by the receive times instead of the sim time')
    p.add_argument('--delay', type=float, default=0.5,
                   help='seconds to wait for subscribers to connect before playing')
    p.set_defaults(handler=_play)


def _warn_one_line() -> None:
    def show(message, category, filename, lineno, file=None, line=None):
        print(f'curla bag: warning: {message}', file=sys.stderr)

    warnings.showwarning = show


def _info(args) -> int:
    from curla_trainer.bag.info import bag_info, format_info

    _warn_one_line()
    info = bag_info(args.bag)
    print(info.as_json() if args.json else format_info(info))
    return 0


def _analysis_row(a) -> dict:
    row = a.record.as_row()
    row['complete'] = a.complete
    row['done_matches'] = a.done_matches
    return row


def _analyze(args) -> int:
    import json
    from pathlib import Path

    from curla_trainer.bag.analyze import analyze_bag, compare_records

    _warn_one_line()
    analyses, _ = analyze_bag(args.bag)
    status = 0
    if args.json:
        print(json.dumps([_analysis_row(a) for a in analyses], indent=2))
    else:
        # several workers: a column says whose each episode is
        workers = len({a.record.worker for a in analyses}) > 1
        print(f'{"ep":>5} ' + (f'{"w":>2} ' if workers else '')
              + f'{"kind":<5} {"laps":>6} {"dist_m":>8} {"km/h":>6} {"coll":>4} '
              f'{"coll/km":>8} {"return":>8} {"steps":>6}  termination')
        for a in analyses:
            r = a.record
            note = '' if a.complete else '  (bag ends mid-episode)'
            print(f'{r.episode:>5} ' + (f'{r.worker:>2} ' if workers else '')
                  + f'{"eval" if r.evaluation else "train":<5} {r.laps:>6.3f} '
                  f'{r.distance_m:>8.1f} {r.avg_speed_kmh:>6.2f} {r.collisions:>4} '
                  f'{r.collisions_per_km:>8.2f} {r.episode_return:>8.2f} {r.steps:>6}  '
                  f'{r.termination.value}{note}')
    if args.compare:
        from curla_trainer.metrics import read_records

        live = {r.episode: r for r in read_records(args.compare)}
        checked = mismatched = 0
        for a in analyses:
            if not a.complete or a.record.episode not in live:
                continue
            checked += 1
            diffs = compare_records(a.record, live[a.record.episode])
            if diffs:
                mismatched += 1
                print(f'episode {a.record.episode} differs from {args.compare}: {diffs}',
                      file=sys.stderr)
        print(f'compared {checked} episodes with {args.compare}: {mismatched} differ',
              file=sys.stderr)
        status = 1 if mismatched else 0
    if args.out:
        out = Path(args.out)
        out.mkdir(parents=True, exist_ok=True)
        _write_outputs(analyses, out, args)
    return status


def _write_outputs(analyses, out, args) -> None:
    from curla_trainer.bag.figures import plot_timeline, plot_trajectory
    from curla_trainer.metrics import MetricsWriter

    csv_path = out / 'bag_metrics.csv'
    csv_path.unlink(missing_ok=True)
    with MetricsWriter(csv_path) as writer:
        for a in analyses:
            writer.write(a.record)
    by_index = {a.record.episode: a for a in analyses}
    chosen = args.episode
    if not chosen:
        chosen = []
        for evaluation in (False, True):
            last = [a.record.episode for a in analyses if a.record.evaluation == evaluation]
            chosen += last[-1:]
    missing = [n for n in chosen if n not in by_index]
    if missing:
        from curla_trainer.bag.reader import BagError

        raise BagError(f'episodes {missing} are not in the bag; it has '
                       f'{sorted(by_index)[:5]}...{sorted(by_index)[-5:]}')
    track = _track(args, analyses)
    written = [csv_path]
    for n in chosen:
        a = by_index[n]
        written.append(plot_trajectory(a, out / f'episode_{n:05d}_trajectory.png', track))
        written.append(plot_timeline(a, out / f'episode_{n:05d}_timeline.png'))
    for path in written:
        print(f'wrote {path}', file=sys.stderr)


def _track(args, analyses):
    from curla_sim.track import get_track

    name = args.track or next((a.summary['track'] for a in analyses if 'track' in a.summary),
                              DEFAULT_TRACK)
    return get_track(name)


def _export(args) -> int:
    from curla_trainer.bag.export import export_episode

    _warn_one_line()
    result = export_episode(args.bag, args.episode, args.out, fps=args.fps, scale=args.scale,
                            overlay=not args.no_overlay, worker=args.worker)
    print(f'wrote {result.path}: {result.frames} frames at {result.fps:.1f} fps '
          f'from {", ".join(result.topics)}', file=sys.stderr)
    return 0


def _play(args) -> int:
    from curla_trainer.ros.bag_player import play_main

    _warn_one_line()
    return play_main(args)

