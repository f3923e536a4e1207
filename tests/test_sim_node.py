import json

import pytest
from rclpy.parameter import Parameter
from sensor_msgs.msg import Image, JointState
from std_srvs.srv import Trigger

from curla_sim.ros import topics
from curla_sim.ros.common import (
    LOCKSTEP_QOS,
    named_values,
    ns_from_stamp,
    stamp_from_ns,
    values_of,
)
from curla_sim.ros.convert import control_msg

pytestmark = pytest.mark.node


@pytest.fixture
def graph(ros):
    from curla_sim.ros.sim_node import SimNode

    sim = ros.add(SimNode(context=ros.context,
                          parameter_overrides=[Parameter('traffic', value=4)]))
    probe = ros.node('probe')
    got = {'image': [], 'status': []}
    probe.create_subscription(Image, topics.IMAGE, got['image'].append, LOCKSTEP_QOS)
    probe.create_subscription(JointState, topics.STATUS, got['status'].append, LOCKSTEP_QOS)
    control = probe.create_publisher(JointState, topics.CONTROL, LOCKSTEP_QOS)
    client = probe.create_client(Trigger, topics.SIM_RESET)

    def spin_until(cond, timeout=10.0):
        return ros.spin_until(cond, timeout)

    def reset():
        assert client.wait_for_service(timeout_sec=5.0)
        fut = client.call_async(Trigger.Request())
        assert spin_until(fut.done)
        return fut.result()

    return sim, got, control, reset, spin_until


def test_reset_then_control_in_image_out_with_the_step_stamp(graph):
    sim, got, control, reset, spin_until = graph
    resp = reset()
    assert resp.success and json.loads(resp.message)['traffic'] == 4
    assert spin_until(lambda: got['image'] and got['status'])
    img, status = got['image'][-1], got['status'][-1]
    t0 = ns_from_stamp(img.header.stamp)
    assert ns_from_stamp(status.header.stamp) == t0
    assert (img.height, img.width, img.encoding) == (80, 160, 'rgb8')
    assert list(status.name) == list(topics.STATUS_FIELDS)
    control.publish(control_msg(img.header.stamp, (0.0, 1.0)))
    assert spin_until(lambda: len(got['image']) == 2 and len(got['status']) == 2)
    assert ns_from_stamp(got['image'][-1].header.stamp) == t0 + 50_000_000
    step = values_of(got['status'][-1])['step']
    assert step == 1.0


def test_stale_and_bad_controls_are_dropped_and_counted(graph):
    sim, got, control, reset, spin_until = graph
    control.publish(control_msg(stamp_from_ns(0), (0.0, 1.0)))
    assert spin_until(lambda: sim.drops.counts.get('control before reset') == 1)
    reset()
    assert spin_until(lambda: got['image'])
    t0 = ns_from_stamp(got['image'][-1].header.stamp)
    # Stamped like the step, but unusable: none of these steps the world.
    bad = [{'steer': 0.0}, {'steer': float('nan'), 'throttle': 0.5},
           {'steer': 0.0, 'throttle': 7.0}, {'steer': 0.0, 'throttle': float('inf')}]
    for values in bad:
        control.publish(named_values(stamp_from_ns(t0), values))
    uneven = control_msg(stamp_from_ns(t0), (0.0, 1.0))
    uneven.position = [0.0]
    control.publish(uneven)
    control.publish(control_msg(stamp_from_ns(t0 + 1), (0.0, 1.0)))
    control.publish(control_msg(stamp_from_ns(t0 - 1), (0.0, 1.0)))
    assert spin_until(lambda: sim.dropped_controls == 8)
    assert sim.drops.counts == {
        'control before reset': 1, 'control missing fields': 1, 'control not finite': 2,
        'control out of range': 1, 'control malformed': 1, 'control future stamp': 1,
        'control stale stamp': 1}
    assert len(got['image']) == 1  # none stepped the world
    answer = control_msg(stamp_from_ns(t0), (-0.25, 1.0))
    control.publish(answer)
    assert spin_until(lambda: len(got['image']) == 2 and len(got['status']) == 2)
    st = values_of(got['status'][-1])
    assert st['throttle'] == 1.0 and st['step'] == 1.0
    before = len(got['image'])
    control.publish(answer)  # the same control again: it was answered already
    assert spin_until(lambda: sim.drops.counts.get('control duplicate') == 1)
    assert len(got['image']) == before
    assert sim.drops.summary().startswith('dropped: control not finite 2, ')


def test_invalid_parameters_are_rejected_with_a_reason(graph):
    sim, got, control, reset, spin_until = graph
    result = sim.set_parameters([Parameter('traffic', value=99)])[0]
    assert not result.successful and '0..30' in result.reason
    result = sim.set_parameters([Parameter('mode', value='warp')])[0]
    assert not result.successful and 'lockstep' in result.reason
    # A negative seed used to pass here and then crash the reset service (numpy's rng).
    result = sim.set_parameters([Parameter('seed', value=-1)])[0]
    assert not result.successful and 'seed must be >= 0' in result.reason
    result = sim.set_parameters([Parameter('start_s', value=float('nan'))])[0]
    assert not result.successful and 'start_s must be finite' in result.reason
    for name, value in (('rate_factor', float('nan')), ('rate_factor', 0.0)):
        result = sim.set_parameters([Parameter(name, value=value)])[0]
        assert not result.successful and '(0, 100]' in result.reason
    result = sim.set_parameters([Parameter('track', value='oval')])[0]
    assert not result.successful and 'read-only' in result.reason
    result = sim.set_parameters([Parameter('lane', value=1)])[0]
    assert result.successful
    assert reset().success  # still alive and resets with the new lane
    assert spin_until(lambda: got['status'] and got['image'])
    st = values_of(got['status'][-1])
    assert st['d'] == pytest.approx(0.0, abs=1e-4) and st['y'] == pytest.approx(1.75, abs=1e-4)


def test_free_run_steps_on_its_timer_with_the_latest_control(graph):
    sim, got, control, reset, spin_until = graph
    result = sim.set_parameters([Parameter('rate_factor', value=10.0),
                                 Parameter('mode', value='free_run')])
    assert all(r.successful for r in result)
    control.publish(control_msg(stamp_from_ns(0), (0.0, 1.0)))
    # No control answers any step, yet the timer keeps stepping, 50 ms of sim time apiece.
    assert spin_until(lambda: len(got['status']) >= 12)
    stamps = [ns_from_stamp(m.header.stamp) for m in got['status']]
    assert all(b - a == 50_000_000 for a, b in zip(stamps[1:], stamps[2:], strict=False))
    assert values_of(got['status'][-1])['throttle'] == 1.0  # the latest control is applied


def test_a_topic_no_loop_node_reads_is_built_only_while_someone_subscribes(
        graph, ros, monkeypatch):
    from nav_msgs.msg import Odometry

    from curla_sim.ros import convert

    sim, got, control, reset, spin_until = graph
    built = []
    odom_msg = convert.odom_msg
    monkeypatch.setattr(convert, 'odom_msg', lambda *a: built.append(1) or odom_msg(*a))

    def step():
        n = len(got['status'])
        control.publish(control_msg(got['image'][-1].header.stamp, (0.0, 1.0)))
        assert spin_until(lambda: len(got['status']) == n + 1)

    reset()
    assert spin_until(lambda: got['image'])
    step()
    assert built == []  # nobody reads /odom: not built, not published
    odom = []
    ros.node('viewer').create_subscription(Odometry, topics.ODOM, odom.append, LOCKSTEP_QOS)
    assert spin_until(lambda: sim._pub_odom.get_subscription_count() == 1)
    step()
    assert spin_until(lambda: odom) and len(built) == 1
    assert ns_from_stamp(odom[-1].header.stamp) == ns_from_stamp(got['status'][-1].header.stamp)


def test_a_worker_under_a_namespace_has_its_own_topics_and_reset(ros):
    from curla_agent.ros.encoder_node import EncoderNode
    from curla_sim.ros.sim_node import SimNode

    ros.add(SimNode(context=ros.context, namespace='/w1'))
    ros.add(EncoderNode(context=ros.context, namespace='/w1'))
    probe = ros.node('probe')
    got = {'root': [], 'latent': [], 'status': []}
    probe.create_subscription(Image, topics.IMAGE, got['root'].append, LOCKSTEP_QOS)
    probe.create_subscription(Image, '/w1' + topics.LATENT, got['latent'].append, LOCKSTEP_QOS)
    probe.create_subscription(JointState, '/w1' + topics.STATUS, got['status'].append,
                              LOCKSTEP_QOS)
    client = probe.create_client(Trigger, '/w1' + topics.SIM_RESET)
    assert client.wait_for_service(timeout_sec=5.0)
    fut = client.call_async(Trigger.Request())
    assert ros.spin_until(fut.done) and fut.result().success
    # the worker's sim -> its encoder -> its latent, all under /w1; nothing at the root
    assert ros.spin_until(lambda: got['latent'] and got['status'], 10.0)
    assert ns_from_stamp(got['latent'][0].header.stamp) == ns_from_stamp(
        got['status'][0].header.stamp)
    assert got['root'] == []
    with pytest.raises(ValueError, match='not a per-worker name'):
        topics.scoped(topics.EPISODE, '/w1')
    assert topics.worker_namespace(0, 1) == '' and topics.worker_namespace(2, 3) == '/w2'
