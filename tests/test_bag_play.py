"""`curla bag play`: a subscriber receives the recorded messages, in order, same stamps."""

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


class VirtualClock:
    """Stands in for bag_player's `time` module: monotonic() moves only when idle() waits.

    The player paces itself by time.monotonic() and waits through idle(seconds); with this
    clock its waits are exact and the test does not depend on the machine's speed.
    """

    def __init__(self):
        self.now = 0.0
        self.waits = []

    def monotonic(self):
        return self.now

    def sleep(self, seconds):
        self.waits.append(seconds)
        self.now += seconds


def _record_publishes(player, clock):
    """Wrap the player's publishers: [(virtual time, topic, data)] of every publish."""
    sent = []
    pubs = dict(player.publishers)
    if player.clock_pub is not None:
        pubs[topics.CLOCK] = player.clock_pub
    for topic, pub in pubs.items():
        def publish(data, topic=topic, real=pub.publish):
            sent.append((clock.now, topic, data))
            real(data)
        pub.publish = publish
    return sent


@pytest.mark.node
def test_play_reaches_a_subscriber_in_order_with_stamps_at_the_rate(bag, ros, monkeypatch):
    from rclpy.qos import DurabilityPolicy, QoSProfile
    from rosgraph_msgs.msg import Clock
    from sensor_msgs.msg import JointState
    from std_msgs.msg import String

    from curla_sim.ros.common import LATCHED_QOS, LOCKSTEP_QOS, ns_from_stamp
    from curla_trainer.ros import bag_player
    from curla_trainer.ros.bag_player import BagPlayer

    path, steps = bag
    recorded = [m for m in BagReader(path).messages()
                if m.topic in (topics.STATUS, topics.REWARD, topics.EPISODE)]
    assert len(steps) == 259 and len(recorded) == 2 * 259 + 3  # 3 episode summaries
    sub_node = ros.node('listener')
    play_node = ros.node('player')
    got, clocks = [], []
    # deep queues: the player sends a step's messages in one burst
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
    rate = 0.5
    player = BagPlayer(play_node, path, PlayOptions(
        rate=rate, topics=(topics.STATUS, topics.REWARD, topics.EPISODE)))
    # the recorded QoS is offered: the episode topic is latched as recorded
    info = sub_node.get_publishers_info_by_topic(topics.EPISODE)
    assert [i.qos_profile.durability for i in info] == [DurabilityPolicy.TRANSIENT_LOCAL]
    assert ros.spin_until(lambda: all(
        p.get_subscription_count() >= 1 for p in player.publishers.values())
        and player.clock_pub.get_subscription_count() >= 1)
    clock = VirtualClock()
    monkeypatch.setattr(bag_player, 'time', clock)
    sent = _record_publishes(player, clock)

    def idle(seconds):
        clock.sleep(seconds)
        ros.spin_once(timeout_sec=0.001)  # drain, and pace the bursts a little

    count = player.play(idle=idle)
    assert ros.spin_until(lambda: len(got) >= len(recorded) and len(clocks) >= len(steps),
                          timeout=5)

    assert count == len(recorded) == player.published
    # Published in file order, each bag message once, every one at its due time: the
    # recorded sim time since the first stamp divided by the rate. The steps are 50 ms
    # apart, so at rate 0.5 step i (status, reward, summary) goes out at 0.1 * i s.
    played = [(t, topic, data) for t, topic, data in sent if topic != topics.CLOCK]
    assert [(topic, data) for _, topic, data in played] == [(m.topic, m.data)
                                                            for m in recorded]
    due = [0.1 * ((m.publish_time_ns - steps[0]['ns']) // 50_000_000) for m in recorded]
    assert [t for t, _, _ in played] == pytest.approx(due, abs=1e-9)
    assert [t for t, topic, _ in played if topic == topics.STATUS] == pytest.approx(
        [0.1 * i for i in range(259)], abs=1e-9)
    # The waits: each step's 0.1 s in two idle(0.05) calls (the player waits <= 50 ms at a
    # time), 258 gaps in all; 25.8 s of virtual time. (Float rounding of the due times
    # leaves a few remainders below 1e-12 s, which the player waits out too.)
    assert [w for w in clock.waits if w > 1e-12] == pytest.approx([0.05] * (2 * 258),
                                                                   abs=1e-12)
    assert all(0 < w < 1e-12 for w in clock.waits if w <= 1e-12)
    assert clock.now == pytest.approx(25.8, abs=1e-9)
    # /clock goes out once per new stamp, just before the first message of that stamp
    kinds = [topic for _, topic, _ in sent]
    firsts = [i for i, topic in enumerate(kinds) if topic == topics.CLOCK]
    assert len(firsts) == 259 and all(kinds[i + 1] == topics.STATUS for i in firsts)

    # What the subscriber received: per topic (ROS orders messages within a topic, not
    # across topics) the same bytes, hence the same stamps, in the recorded order
    for topic in (topics.STATUS, topics.REWARD, topics.EPISODE):
        received = [bytes(d) for t, d in got if t == topic]
        assert received == [m.data for m in recorded if m.topic == topic], topic
    stamps = [leading_stamp_ns(bytes(d)) for t, d in got if t == topics.STATUS]
    assert stamps == [s['ns'] for s in steps]
    # /clock: one tick per recorded stamp, the sim times of the steps, in order
    assert clocks == [s['ns'] for s in steps]


@pytest.mark.node
def test_pause_holds_messages_and_paused_time_does_not_count(bag, ros, monkeypatch):
    from curla_trainer.ros import bag_player
    from curla_trainer.ros.bag_player import BagPlayer

    path, _ = bag
    player = BagPlayer(ros.node('player'), path,
                       PlayOptions(rate=1000.0, topics=(topics.EPISODE,)))
    clock = VirtualClock()
    monkeypatch.setattr(bag_player, 'time', clock)
    sent = _record_publishes(player, clock)
    # the key poll runs once per pass of the wait loop: pause, 10 more passes, resume
    presses = iter([True] + [False] * 10 + [True])
    held = []

    def idle(seconds):
        held.append((player.published, seconds))
        clock.sleep(seconds)

    count = player.play(idle=idle, keys=lambda: next(presses, False))
    assert count == 3 and not player.paused
    # paused for 11 passes of 50 ms each, with nothing sent
    assert held[:11] == [(0, 0.05)] * 11
    # The summaries are stamped 3.9, 6.15 and 12.65 s; at rate 1000 they are due 0, 2.25
    # and 8.75 ms after the first. The 0.55 s paused do not count against them: the first
    # goes out on resuming, the others 2.25 and 8.75 ms later, not at once.
    assert [t for t, topic, _ in sent if topic == topics.EPISODE] == pytest.approx(
        [0.55, 0.55225, 0.55875], abs=1e-9)
    assert [w for _, w in held[11:]] == pytest.approx([0.00225, 0.0065], abs=1e-9)
    assert [n for n, _ in held[11:]] == [1, 2]
