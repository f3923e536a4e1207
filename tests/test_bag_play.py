"""`curla bag play`: a subscriber receives the recorded messages, in order, same stamps."""

import time

import pytest

from curla_sim.ros import topics
from curla_trainer.bag.cdr import leading_stamp_ns
from curla_trainer.bag.playback import PlayOptions, schedule, selected_topics
from curla_trainer.bag.reader import BagError, BagReader
from curla_trainer.bag.synthetic import synthetic_run, write_run_bag


@pytest.fixture(scope='module')
def bag(tmp_path_factory):
    steps, _, summaries = synthetic_run()
    return write_run_bag(tmp_path_factory.mktemp('bags') / 'run', steps, summaries,
                         clock_topic=False), steps


@pytest.mark.unit
def test_schedule_paces_by_sim_time_and_clips(bag):
    path, steps = bag
    reader = BagReader(path)
    opts = PlayOptions(rate=2.0, start_s=1.0, end_s=2.0)
    plan = list(schedule(reader, opts, [topics.STATUS]))
    # stamps every 50 ms from t = 1.0 s: 1.0..2.0 s after the start are steps 20..40
    assert [m.publish_time_ns for _, m in plan] == [s['ns'] for s in steps[20:41]]
    assert [round(t, 9) for t, _ in plan] == [round(0.025 * i, 9) for i in range(21)]
    with pytest.raises(BagError, match='not in the bag'):
        selected_topics(reader, PlayOptions(topics=('/nope',)))
    with pytest.raises(BagError, match='rate must be > 0'):
        PlayOptions(rate=0)


def _spin_until(executor, cond, timeout=5.0):
    deadline = time.monotonic() + timeout
    while not cond() and time.monotonic() < deadline:
        executor.spin_once(timeout_sec=0.02)


@pytest.mark.node
def test_play_reaches_a_subscriber_in_order_with_stamps(bag):
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.qos import DurabilityPolicy, QoSProfile
    from rosgraph_msgs.msg import Clock
    from sensor_msgs.msg import JointState
    from std_msgs.msg import String

    from curla_sim.ros.common import LATCHED_QOS, LOCKSTEP_QOS, ns_from_stamp
    from curla_trainer.ros.bag_player import BagPlayer

    path, steps = bag
    recorded = [m for m in BagReader(path).messages()
                if m.topic in (topics.STATUS, topics.REWARD, topics.EPISODE)]
    ctx = rclpy.Context()
    rclpy.init(context=ctx)
    try:
        sub_node = rclpy.create_node('listener', context=ctx)
        play_node = rclpy.create_node('player', context=ctx)
        executor = SingleThreadedExecutor(context=ctx)
        executor.add_node(sub_node)
        executor.add_node(play_node)
        got, clocks = [], []
        # deep queues: at rate 50 the player bursts faster than one spin_once drains
        deep = QoSProfile(depth=1000, reliability=LOCKSTEP_QOS.reliability)
        deep_latched = QoSProfile(depth=10, reliability=LATCHED_QOS.reliability,
                                  durability=LATCHED_QOS.durability)
        for topic, cls, qos in ((topics.STATUS, JointState, deep),
                                (topics.REWARD, JointState, deep),
                                (topics.EPISODE, String, deep_latched)):
            sub_node.create_subscription(
                cls, topic, lambda data, t=topic: got.append((t, data)), qos, raw=True)
        sub_node.create_subscription(Clock, topics.CLOCK,
                                     lambda m: clocks.append(ns_from_stamp(m.clock)), deep)
        player = BagPlayer(play_node, path, PlayOptions(
            rate=50.0, topics=(topics.STATUS, topics.REWARD, topics.EPISODE)))
        # the recorded QoS is offered: the episode topic is latched as recorded
        info = sub_node.get_publishers_info_by_topic(topics.EPISODE)
        assert [i.qos_profile.durability for i in info] == [DurabilityPolicy.TRANSIENT_LOCAL]
        _spin_until(executor, lambda: all(
            p.get_subscription_count() >= 1 for p in player.publishers.values())
            and player.clock_pub.get_subscription_count() >= 1)
        t0 = time.monotonic()
        count = player.play(idle=lambda s: executor.spin_once(timeout_sec=s))
        elapsed = time.monotonic() - t0
        _spin_until(executor, lambda: len(got) >= len(recorded) and len(clocks) >= len(steps),
                    timeout=3)
    finally:
        rclpy.try_shutdown(context=ctx)

    assert count == len(recorded)
    # per topic (ROS orders messages within a topic, not across topics): the same bytes,
    # hence the same stamps, in the recorded order
    for topic in (topics.STATUS, topics.REWARD, topics.EPISODE):
        received = [bytes(d) for t, d in got if t == topic]
        assert received == [m.data for m in recorded if m.topic == topic], topic
    stamps = [leading_stamp_ns(bytes(d)) for t, d in got if t == topics.STATUS]
    assert stamps == [s['ns'] for s in steps]
    # /clock: one tick per recorded stamp, the sim times of the steps, in order
    assert clocks == [s['ns'] for s in steps]
    # 12.85 s of sim time at rate 50 is 0.26 s; it must not be instantaneous
    assert 0.2 < elapsed < 5.0


@pytest.mark.node
def test_pause_holds_messages(bag):
    import rclpy

    from curla_trainer.ros.bag_player import BagPlayer

    path, _ = bag
    ctx = rclpy.Context()
    rclpy.init(context=ctx)
    try:
        node = rclpy.create_node('player', context=ctx)
        player = BagPlayer(node, path, PlayOptions(rate=1000.0, topics=(topics.EPISODE,)))
        presses = iter([True] + [False] * 10 + [True])
        held = []

        def idle(seconds):
            held.append(player.published)
            time.sleep(0.001)

        count = player.play(idle=idle, keys=lambda: next(presses, False))
    finally:
        rclpy.try_shutdown(context=ctx)
    assert held[:10] == [0] * 10  # nothing goes out while paused
    assert count == 3 and not player.paused
