"""The nodes' input checks (curla_sim.ros.drops, the latent checks, the join), without ROS."""

import math
from types import SimpleNamespace

import numpy as np
import pytest

from curla_sim.ros import topics
from curla_sim.ros.drops import (
    DropCounter,
    RecentStamps,
    Rejected,
    StatusSequence,
    control_stamp_problem,
    control_values,
    named_record,
    reward_values,
    status_values,
    warn_drop,
)
from curla_sim.ros.join import StampJoin

pytestmark = pytest.mark.unit


def js(values=None, names=None, positions=None):
    """A JointState stand-in: `values` as name/position, or the two lists as given."""
    if values is not None:
        names, positions = list(values), [float(v) for v in values.values()]
    return SimpleNamespace(name=names, position=positions)


def status(**overrides):
    values = {f: 0.0 for f in topics.STATUS_FIELDS}
    values.update(step=3.0, episode=2.0, speed_mps=4.5, throttle=0.5)
    values.update(overrides)
    return js(values)


def reason(fn, *args, **kwargs):
    with pytest.raises(Rejected) as info:
        fn(*args, **kwargs)
    return info.value.reason


def test_drop_counter_counts_per_reason_and_summarises_most_frequent_first():
    drops = DropCounter()
    assert drops.summary() == 'dropped nothing' and drops.total == 0
    assert [drops.drop('control stale stamp') for _ in range(3)] == [1, 2, 3]
    for _ in range(12):
        drops.drop('status missing fields')
    drops.drop('image duplicate')
    assert drops.total == 16
    assert drops.summary() == ('dropped: status missing fields 12, control stale stamp 3, '
                               'image duplicate 1')


def test_warn_drop_logs_the_first_of_each_reason_then_throttles():
    calls = []
    logger = SimpleNamespace(warning=lambda text, **kw: calls.append((text, kw)))
    drops = DropCounter()
    warn_drop(logger, drops, 'a', 'x')
    warn_drop(logger, drops, 'a', 'y', throttle_s=3.0)
    warn_drop(logger, drops, 'b', 'z')
    assert calls == [('dropped a (#1): x', {}),
                     ('dropped a (#2): y', {'throttle_duration_sec': 3.0}),
                     ('dropped b (#1): z', {})]


def test_named_record_rejects_length_mismatch_repeats_missing_and_non_finite():
    assert named_record(js({'a': 1, 'b': 2, 'c': 3}), ('a', 'b'), ('c', 'd')) == {
        'a': 1.0, 'b': 2.0, 'c': 3.0}
    assert reason(named_record, js(names=['a', 'b'], positions=[1.0]), ('a',)) == 'malformed'
    assert reason(named_record, js(names=['a'], positions=[1.0, 2.0]), ('a',)) == 'malformed'
    assert reason(named_record, js(names=['a', 'a'], positions=[1.0, 2.0]), ('a',)) == \
        'malformed'
    assert reason(named_record, js({'a': 1}), ('a', 'b')) == 'missing fields'
    for bad in (math.nan, math.inf, -math.inf):
        assert reason(named_record, js({'a': bad}), ('a',)) == 'not finite'
        # an optional field is checked too when present
        assert reason(named_record, js({'a': 0, 'o': bad}), ('a',), ('o',)) == 'not finite'
    # an unused extra field may be anything
    assert named_record(js({'a': 0, 'extra': math.nan}), ('a',)) == {'a': 0.0}


def test_control_values_drop_out_of_range_unless_clamping_and_round_tiny_excess():
    assert control_values(js({'steer': -0.3, 'throttle': 1.0})) == {'steer': -0.3,
                                                                     'throttle': 1.0}
    assert control_values(js({'steer': 1.0 + 1e-9, 'throttle': 0.0, 'brake': 0.2})) == {
        'steer': 1.0, 'throttle': 0.0, 'brake': 0.2}
    assert reason(control_values, js({'steer': 0.0, 'throttle': 7.0})) == 'out of range'
    assert reason(control_values, js({'steer': -1.5, 'throttle': 0.5})) == 'out of range'
    assert reason(control_values, js({'steer': 0.0, 'throttle': 0.5, 'brake': -1})) == \
        'out of range'
    assert control_values(js({'steer': -3.0, 'throttle': 7.0}), clamp=True) == {
        'steer': -1.0, 'throttle': 1.0}
    assert reason(control_values, js({'steer': math.nan, 'throttle': 0.5}), clamp=True) == \
        'not finite'
    assert reason(control_values, js({'steer': 0.0})) == 'missing fields'


def test_status_values_need_every_field_and_possible_counts_and_flags():
    values = status_values(status())
    assert list(values) == list(topics.STATUS_FIELDS) and values['speed_mps'] == 4.5
    no_episode = {f: 0.0 for f in topics.STATUS_FIELDS if f != 'episode'}
    assert reason(status_values, js(no_episode)) == 'missing fields'  # the KeyError
    assert reason(status_values, status(d=math.nan)) == 'not finite'
    assert reason(status_values, status(step=-1.0)) == 'out of range'
    assert reason(status_values, status(episode=2.5)) == 'out of range'
    assert reason(status_values, status(eval=0.5)) == 'out of range'
    assert reason(status_values, status(throttle=3.0)) == 'out of range'
    assert status_values(status(x=-1e9, collision_other=-1.0))['x'] == -1e9


def test_reward_values_need_flags_and_truncated_implies_done():
    good = {'reward': -10.0, 'done': 1.0, 'truncated': 0.0, 'episode': 4.0, 'step': 17.0}
    assert reward_values(js(good)) == good
    assert reason(reward_values, js({**good, 'done': 2.0})) == 'out of range'
    assert reason(reward_values, js({**good, 'done': 0.0, 'truncated': 1.0})) == 'out of range'
    assert reason(reward_values, js({**good, 'reward': math.inf})) == 'not finite'
    assert reason(reward_values, js({'reward': 1.0})) == 'missing fields'
    older = {k: v for k, v in good.items() if k != 'truncated'}
    assert reward_values(js(older)) == {**good, 'truncated': 0.0}


def test_control_stamp_problem_names_each_way_of_not_answering_the_step():
    assert control_stamp_problem(100, None, None) == 'before reset'
    assert control_stamp_problem(100, 100, 50) is None
    assert control_stamp_problem(50, 100, 50) == 'duplicate'
    assert control_stamp_problem(20, 100, 50) == 'stale stamp'
    assert control_stamp_problem(101, 100, 50) == 'future stamp'


def test_recent_stamps_forget_the_oldest_beyond_capacity():
    recent = RecentStamps(capacity=2)
    for stamp in (1, 2, 3):
        recent.add(stamp)
    assert 1 not in recent and 2 in recent and 3 in recent


P = 50_000_000  # the control period, ns


def test_status_sequence_accepts_exactly_the_next_step_of_the_replied_episode():
    seq = StatusSequence()
    assert seq.admit(7, 0, 1000) == 'between episodes'
    seq.await_reset()
    seq.begin(7, 1000, P)
    assert seq.admit(7, 1, 1000 + P) == 'unexpected step'  # step 0 first
    assert seq.admit(6, 0, 1000) == 'wrong episode'
    assert seq.admit(7, 0, 999) == 'wrong stamp'
    assert seq.admit(7, 0, 1000) is None
    assert seq.admit(7, 0, 1000) == 'duplicate'  # the same status again
    assert seq.admit(7, 1, 1000 + P + 1) == 'wrong stamp'  # off the sim's grid
    assert seq.admit(7, 1, 1000 + P) is None
    assert seq.admit(7, 0, 1000) == 'stale step'
    assert seq.admit(7, 3, 1000 + 3 * P) == 'unexpected step'
    assert seq.next_step == 2 and seq.expected_stamp(2) == 1000 + 2 * P
    seq.end()
    assert seq.admit(7, 2, 1000 + 2 * P) == 'between episodes'


def test_status_sequence_without_a_period_needs_later_stamps():
    seq = StatusSequence()
    seq.begin(1, 500, None)
    assert seq.admit(1, 0, 500) is None
    assert seq.admit(1, 1, 500) == 'wrong stamp'
    assert seq.admit(1, 1, 501) is None


def test_status_sequence_holds_early_step_0_and_hands_back_the_replied_one():
    seq = StatusSequence(hold_capacity=3)
    seq.await_reset()
    assert seq.hold(3, 0, 900, 'forged first') is None  # another stamp: not the sim's
    assert seq.hold(3, 0, 1000, 'real') is None
    assert seq.hold(3, 0, 1000, 'replay') == 'duplicate'  # the first copy is kept
    assert seq.hold(3, 4, 1000, 'x') == 'between episodes'
    assert seq.hold(2, 0, 1000, 'other episode') is None
    assert seq.hold(3, 0, 1100, 'one more') == 'early overflow'
    assert seq.begin(3, 1000, P) == ('real', 2)
    assert seq.admit(3, 0, 1000) is None  # held or not, step 0 is then admitted once
    seq.await_reset()
    assert seq.begin(4, 2000, P) == (None, 0)


def test_join_reports_stale_and_duplicate_parts_and_a_replaced_part_wins():
    j = StampJoin(('latent', 'status'))
    assert j.put(10, 'latent', 'forged', now=0.0) is None and j.last_drop is None
    assert j.put(10, 'latent', 'real', now=0.0) is None and j.last_drop == 'duplicate'
    assert j.put(10, 'status', 'S', now=0.0) == {'latent': 'real', 'status': 'S'}
    assert j.put(10, 'status', 'S', now=0.0) is None and j.last_drop == 'duplicate'
    assert j.put(5, 'status', 'S', now=0.0) is None and j.last_drop == 'stale stamp'
    assert j.put(20, 'status', 'S', now=0.0) is None and j.last_drop is None


def test_join_beyond_capacity_discards_the_newest_stamp():
    j = StampJoin(('a', 'b'), capacity=2)
    j.put(1, 'b', 'real', now=0.0)
    j.put(10**15, 'b', 'far ahead', now=0.0)
    assert j.put(10**16, 'b', 'further', now=0.0) is None and j.last_drop == 'over capacity'
    j.put(2, 'b', 'x', now=0.0)  # evicts 10**15, the newest then
    assert j.last_drop is None and len(j) == 2
    assert j.put(1, 'a', 'A', now=0.0) == {'a': 'A', 'b': 'real'}


def test_join_expire_skips_steps_that_did_not_stop_the_loop_or_are_refused():
    j = StampJoin(('latent', 'status', 'reward'), timeout_s=1.0,
                  partial_ok=('latent', 'status'))
    # a foreign pair far ahead, then the loop keeps completing steps: never acted on
    j.put(999, 'latent', 'L', now=0.0)
    j.put(999, 'status', 'S', now=0.0)
    for part in ('latent', 'status', 'reward'):
        j.put(1, part, part, now=0.5)
    assert j.expire(now=2.0) == [] and len(j) == 0
    # a real step whose reward was lost: nothing completed since, so it is handed back
    j.put(2, 'latent', 'L2', now=2.0)
    j.put(2, 'status', 'S2', now=2.0)
    assert j.expire(now=3.1) == [(2, {'latent': 'L2', 'status': 'S2'})]
    # refused by the caller: discarded, and the stamp does not count as handled
    j.put(4, 'latent', 'L4', now=4.0)
    j.put(4, 'status', 'S4', now=4.0)
    assert j.expire(now=5.1, accept=lambda parts: False) == []
    assert j.put(3, 'latent', 'L3', now=5.2) is None and j.last_drop is None


def test_agent_latent_checks_layout_size_and_values():
    from std_msgs.msg import Header

    from curla_agent.ros.latent_msgs import ImageMessageError, agent_latent, latent_msg

    header = Header()
    good = latent_msg(np.arange(4, dtype=np.float32), header)
    np.testing.assert_array_equal(agent_latent(good, 4), np.arange(4, dtype=np.float32))

    def why(msg, z=4):
        with pytest.raises(ImageMessageError) as info:
            agent_latent(msg, z)
        return info.value.reason

    assert why(good, z=64) == 'wrong size'
    nan = latent_msg(np.array([0, np.nan, 0, 0], np.float32), header)
    assert why(nan) == 'not finite'
    rgb = latent_msg(np.zeros(4, np.float32), header)
    rgb.encoding = 'rgb8'
    assert why(rgb) == 'wrong encoding'
    short = latent_msg(np.zeros(4, np.float32), header)
    short.data = bytes(short.data)[:-2]
    assert why(short) == 'truncated'
    big = latent_msg(np.zeros(4, np.float32), header)
    big.is_bigendian = 1
    assert why(big) == 'malformed'


def test_image_to_array_names_the_problem():
    from curla_agent.ros.latent_msgs import ImageMessageError, image_to_array
    from curla_sim.ros.common import stamp_from_ns
    from curla_sim.ros.convert import image_msg

    frame = np.zeros((80, 160, 3), np.uint8)

    def why(msg):
        with pytest.raises(ImageMessageError) as info:
            image_to_array(msg, (80, 160, 3))
        return info.value.reason

    bgr = image_msg(stamp_from_ns(0), frame)
    bgr.encoding = 'bgr8'
    short = image_msg(stamp_from_ns(0), frame)
    short.data = bytes(short.data)[:-3]
    padded = image_msg(stamp_from_ns(0), frame)
    padded.step = 160 * 3 + 4
    assert [why(m) for m in (bgr, image_msg(stamp_from_ns(0), frame[:40]), short, padded)] == [
        'wrong encoding', 'wrong size', 'truncated', 'malformed']
