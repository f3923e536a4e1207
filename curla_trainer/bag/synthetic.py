"""Synthetic runs for bag tests and benchmarks: a step stream fed to the episode core and a bag.

Messages are CDR-encoded with mcap_ros2's encoder from the installed .msg definitions:
exact wire bytes, no rclpy (so these helpers also serve the unit tier).
"""

import json

import numpy as np

from curla_sim.ros import topics
from curla_trainer.bag import BagWriter, QosSpec
from curla_trainer.bag.msgdef import message_definition
from curla_trainer.episode import EpisodeTracker, StepStatus

DT_NS = 50_000_000  # 20 Hz control
_ENCODERS = {}

TYPES = {
    topics.STATUS: 'sensor_msgs/msg/JointState',
    topics.REWARD: 'sensor_msgs/msg/JointState',
    topics.EPISODE: 'std_msgs/msg/String',
    topics.IMAGE: 'sensor_msgs/msg/Image',
    topics.CLOCK: 'rosgraph_msgs/msg/Clock',
}


def encode(type_name, value):
    """CDR bytes of `value` (a dict) as the ROS 2 message `type_name`."""
    from mcap_ros2._dynamic import serialize_dynamic

    if type_name not in _ENCODERS:
        _ENCODERS[type_name] = serialize_dynamic(type_name, message_definition(type_name))
    return bytes(_ENCODERS[type_name][type_name](value))


def _stamp(ns):
    return {'sec': ns // 1_000_000_000, 'nanosec': ns % 1_000_000_000}


def joint_state(ns, values):
    """A serialized sensor_msgs/JointState stamped `ns` with `values` as name -> position."""
    return encode('sensor_msgs/msg/JointState', {
        'header': {'stamp': _stamp(ns), 'frame_id': ''},
        'name': list(values), 'position': [float(v) for v in values.values()],
        'velocity': [], 'effort': [],
    })


def image(ns, pixels):
    """A serialized rgb8 sensor_msgs/Image stamped `ns` from an (h, w, 3) uint8 array."""
    h, w, _ = pixels.shape
    return encode('sensor_msgs/msg/Image', {
        'header': {'stamp': _stamp(ns), 'frame_id': 'camera'}, 'height': h, 'width': w,
        'encoding': 'rgb8', 'is_bigendian': 0, 'step': 3 * w, 'data': pixels.tobytes(),
    })


def latent(ns, values):
    """A serialized 32FC1 latent Image (1 x z, the layout of curla_agent.ros.latent_msgs)."""
    data = np.ascontiguousarray(values, '<f4')
    return encode('sensor_msgs/msg/Image', {
        'header': {'stamp': _stamp(ns), 'frame_id': ''}, 'height': 1, 'width': data.size,
        'encoding': '32FC1', 'is_bigendian': 0, 'step': 4 * data.size, 'data': data.tobytes(),
    })


def clock(ns):
    """A serialized rosgraph_msgs/Clock at `ns`."""
    return encode('rosgraph_msgs/msg/Clock', {'clock': _stamp(ns)})


def string(text):
    """A serialized std_msgs/String."""
    return encode('std_msgs/msg/String', {'data': text})


def _profiles():
    """Speed (km/h), d (m), laps increment and collision intensity per step, per episode."""
    rng = np.random.default_rng(7)
    eps = []
    # 0: training, drives, bumps twice, then leaves the lane (off_lane)
    n = 60
    eps.append(dict(eval=False, speed=np.linspace(0, 50, n) + rng.normal(0, 0.3, n),
                    d=np.concatenate([rng.normal(0, 0.2, n - 5), [1.5, 2.2, 2.8, 3.2, 3.5]]),
                    dlaps=0.002, hits={10: 40.0, 11: 15.0, 30: 200.0}))
    # 1: evaluation, finishes the laps (laps jumps past 3.0 at step 44)
    n = 50
    eps.append(dict(eval=True, speed=np.full(n, 61.25), d=rng.normal(0, 0.1, n),
                    dlaps=0.05, hits={}))
    # 2: training, stops: below 1 km/h for 5 s ends it
    n = 160
    eps.append(dict(eval=False, speed=np.concatenate([np.linspace(20, 0.5, 30),
                                                      np.full(n - 30, 0.4)]),
                    d=rng.normal(0, 0.3, n), dlaps=0.0005, hits={5: 3.0}))
    # 3: training, the run is killed mid-episode
    n = 25
    eps.append(dict(eval=False, speed=np.linspace(0, 30, n), d=np.zeros(n), dlaps=0.001,
                    hits={}))
    return eps


def synthetic_run(rules=None, image_shape=(8, 16)):
    """Episodes as the trainer would produce them; the live records from EpisodeTracker.

    Returns (steps, live_records): steps is a list of dicts with 'ns', 'status', 'reward',
    'image', 'episode'; live_records the finished episodes' EpisodeRecord (the killed one
    has none, as in metrics.csv).
    """
    tracker = EpisodeTracker(rules)
    ns = 1_000_000_000
    rng = np.random.default_rng(11)
    steps, records, summaries = [], [], []
    train_done = 0
    for index, p in enumerate(_profiles()):
        tracker.reset()
        laps = 0.0
        killed = index == 3
        context = dict(episode=index, train_episode=train_done, agent='curla',
                       stage=1 + (index >= 2), evaluation=p['eval'], seed=100 + index,
                       traffic=0 if index < 2 else 5, start_s=50.0 * index)
        for k in range(len(p['speed'])):
            laps = laps + p['dlaps'] if k else 0.0
            if p['eval'] and k == 44:
                laps = 3.01
            status = {name: 0.0 for name in topics.STATUS_FIELDS}
            status.update(step=k, episode=index, eval=float(p['eval']),
                          speed_kmh=float(p['speed'][k]), speed_mps=float(p['speed'][k]) / 3.6,
                          d=float(p['d'][k]), laps=laps,
                          collision_intensity=float(p['hits'].get(k, 0.0)),
                          x=100.0 + k, y=-5.0 + 0.1 * k, yaw=0.01 * k, progress=2.0 * k)
            reward = 0.0 if k == 0 else float(rng.uniform(-1, 1))
            live = StepStatus(ns / 1e9, status['speed_kmh'], status['d'], laps,
                              status['collision_intensity'], reward)
            outcome = tracker.step(live)
            pixels = np.full((*image_shape, 3), (k * 5) % 256, np.uint8)
            steps.append(dict(ns=ns, status=status, image=pixels, episode=index,
                              reward={'reward': reward, 'done': float(outcome.done),
                                      'episode': float(index), 'step': float(k)}))
            ns += DT_NS
            if outcome.done:
                break
        if killed:
            break
        assert tracker.done, f'synthetic episode {index} did not end'
        record = tracker.record(**context, wall_time_s=1.7e9 + index)
        records.append(record)
        summaries.append((ns - DT_NS, record))
        if not p['eval']:
            train_done += 1
    return steps, records, summaries


def write_run_bag(directory, steps, summaries, images=True, clock_topic=True, image_every=1):
    """Write the synthetic run the way the recorder would (receive order, stamps)."""
    by_end = {ns: rec for ns, rec in summaries}
    wall = 1_700_000_000_000_000_000
    with BagWriter(directory) as writer:
        for topic, type_name in TYPES.items():
            if (topic == topics.IMAGE and not images) or (topic == topics.CLOCK and
                                                          not clock_topic):
                continue
            qos = QosSpec(durability='transient_local', depth=1) if topic == topics.EPISODE \
                else QosSpec()
            writer.add_topic(topic, type_name, [qos])
        for s in steps:
            ns = s['ns']
            wall += 1_000_000
            if clock_topic:
                writer.write(topics.CLOCK, clock(ns), wall, ns)
            if images and s['status']['step'] % image_every == 0:
                writer.write(topics.IMAGE, image(ns, s['image']), wall + 1, ns)
            writer.write(topics.STATUS, joint_state(ns, s['status']), wall + 2, ns)
            writer.write(topics.REWARD, joint_state(ns, s['reward']), wall + 3, ns)
            if ns in by_end:
                writer.write(topics.EPISODE, string(json.dumps(by_end[ns].as_row())),
                             wall + 4, ns)
    return directory


def worker_runs(workers=2, rules=None, image_shape=(8, 16)):
    """`synthetic_run` once per worker, numbered as the trainer numbers several workers.

    Every worker runs the same episodes on the same stamps (their sims' own time), so
    stamps and sim episode ids repeat across workers; the trainer's episode numbers go
    round the workers from the last one (worker N-1's first episode is the run's 0), so the
    run's order is not the workers' order. Returns (streams, live_records): per worker
    (steps, [(end ns, record, sim episode)]), and every finished record by trainer episode.
    """
    import dataclasses

    streams, live = [], []
    for k in range(workers):
        steps, records, summaries = synthetic_run(rules, image_shape)
        numbered = []
        for sim_episode, (ns, record) in enumerate(summaries):
            episode = sim_episode * workers + (workers - 1 - k)
            numbered.append((ns, dataclasses.replace(record, episode=episode, worker=k),
                             sim_episode))
        streams.append((steps, numbered))
        live += [record for _, record, _ in numbered]
    return streams, sorted(live, key=lambda r: r.episode)


def write_workers_bag(directory, streams, images=True, lag=3):
    """Write several workers' synthetic runs as the recorder would: each under /w<k>.

    The workers step in turn, worker k `lag` * k steps behind worker 0 (so its stamps go
    back from the last one in the bag); each summary carries its `worker` and
    `sim_episode`, as the trainer's do.
    """
    workers = len(streams)
    spaces = [topics.worker_namespace(k, workers) for k in range(workers)]
    wall = 1_700_000_000_000_000_000
    with BagWriter(directory) as writer:
        for ns_ in spaces:
            for topic in (topics.CLOCK, topics.IMAGE, topics.STATUS, topics.REWARD):
                if topic != topics.IMAGE or images:
                    writer.add_topic(topics.scoped(topic, ns_), TYPES[topic], [QosSpec()])
        writer.add_topic(topics.EPISODE, TYPES[topics.EPISODE],
                         [QosSpec(durability='transient_local', depth=1)])
        ends = [{ns: (rec, sim) for ns, rec, sim in summaries} for _, summaries in streams]
        for t in range(max(len(steps) for steps, _ in streams) + lag * (workers - 1)):
            for k, (steps, _) in enumerate(streams):
                i = t - lag * k
                if not 0 <= i < len(steps):
                    continue
                s, ns = steps[i], steps[i]['ns']
                wall += 1_000_000

                def put(topic, data, at, ns=ns, k=k):
                    writer.write(topics.scoped(topic, spaces[k]), data, at, ns)

                put(topics.CLOCK, clock(ns), wall)
                if images:
                    put(topics.IMAGE, image(ns, s['image']), wall + 1)
                put(topics.STATUS, joint_state(ns, s['status']), wall + 2)
                put(topics.REWARD, joint_state(ns, s['reward']), wall + 3)
                if ns in ends[k]:
                    record, sim_episode = ends[k][ns]
                    row = {**record.as_row(), 'sim_episode': sim_episode}
                    writer.write(topics.EPISODE, string(json.dumps(row)), wall + 4, ns)
    return directory
