"""Recording: rosbag2 MCAP writer round trip (mcap + rosbags readers), policy, recorder node."""

import time

import numpy as np
import pytest
import yaml

from curla_sim.ros import topics
from curla_trainer.bag import BagReader, BagWriteError, BagWriter, QosSpec, RecordingConfig
from curla_trainer.bag.policy import keep_message
from curla_trainer.errors import ConfigError

STAMPS = [1_000_000_000 + 50_000_000 * i for i in range(4)]


def _messages():
    from nav_msgs.msg import Odometry
    from sensor_msgs.msg import Image
    from std_msgs.msg import String

    from curla_sim.ros.common import named_values, stamp_from_ns

    rng = np.random.default_rng(3)
    out = []
    for k, ns in enumerate(STAMPS):
        img = Image(height=3, width=4, encoding='rgb8', is_bigendian=0, step=12)
        img.header.stamp = stamp_from_ns(ns)
        img.header.frame_id = 'camera'
        img.data = rng.integers(0, 256, 36, dtype=np.uint8).tobytes()
        status = named_values(stamp_from_ns(ns), {n: k + 0.25 * i for i, n in
                                                  enumerate(topics.STATUS_FIELDS)})
        status.velocity = [1.5, -2.0]
        odom = Odometry()
        odom.header.stamp = stamp_from_ns(ns)
        odom.header.frame_id = 'odom'
        odom.child_frame_id = 'base_link'
        odom.pose.pose.position.x = 10.0 + k
        odom.pose.pose.position.y = -3.5
        odom.pose.pose.orientation.z = 0.5
        odom.pose.pose.orientation.w = 0.75
        odom.pose.covariance = [float(i) for i in range(36)]
        odom.twist.twist.linear.x = 7.25
        odom.twist.twist.angular.z = -0.125
        text = String(data=f'{{"episode": {k}, "laps": 0.5}}')
        out.append((ns, [(topics.IMAGE, img), (topics.STATUS, status), (topics.ODOM, odom),
                         (topics.EPISODE, text)]))
    return out


TYPES = {
    topics.IMAGE: 'sensor_msgs/msg/Image',
    topics.STATUS: 'sensor_msgs/msg/JointState',
    topics.ODOM: 'nav_msgs/msg/Odometry',
    topics.EPISODE: 'std_msgs/msg/String',
}
LATCHED = QosSpec(durability='transient_local', depth=1)


class Wire:
    """Serialize messages the way the recorder receives them: publish, take raw bytes.

    `rclpy.serialization.serialize_message` returns the CDR bytes plus up to 8 bytes of
    uninitialised tail on this build (rosbags then rejects a JointState with 'CDR message
    size mismatch'); the bytes a `raw=True` subscription receives are exact.
    """

    def __init__(self, ros):
        self.ros = ros
        self.node = ros.node('wire')
        self.pubs = {}
        self.got = []

    def __call__(self, msg):
        cls = type(msg)
        if cls not in self.pubs:
            topic = f'/wire_{cls.__name__.lower()}'
            self.node.create_subscription(cls, topic, self.got.append, 10, raw=True)
            self.pubs[cls] = self.node.create_publisher(cls, topic, 10)
            self.ros.spin_until(lambda: self.pubs[cls].get_subscription_count() >= 1)
        self.got.clear()
        self.pubs[cls].publish(msg)
        assert self.ros.spin_until(lambda: bool(self.got), timeout=2), \
            'loopback message not received'
        return self.got[0]


@pytest.fixture
def wire(ros):
    return Wire(ros)


def _write_bag(directory, serialize):
    steps = _messages()
    with BagWriter(directory) as writer:
        for topic, type_name in TYPES.items():
            qos = [LATCHED] if topic == topics.EPISODE else [QosSpec()]
            writer.add_topic(topic, type_name, qos)
        for k, (ns, msgs) in enumerate(steps):
            for j, (topic, msg) in enumerate(msgs):
                writer.write(topic, serialize(msg), 5_000 + 10 * k + j, ns)
    return steps


def _same(ours, theirs):
    """Compare an rclpy message with a decoded one (mcap_ros2 or rosbags), every field."""
    if hasattr(ours, 'get_fields_and_field_types'):
        for name in ours.get_fields_and_field_types():
            _same(getattr(ours, name), getattr(theirs, name))
    elif isinstance(ours, (bytes, bytearray)) or (
            hasattr(ours, 'typecode') and ours.typecode == 'B'):
        assert bytes(ours) == bytes(theirs)
    elif isinstance(ours, (list, tuple)) or hasattr(ours, 'typecode') or isinstance(
            ours, np.ndarray):
        assert list(ours) == list(theirs)
    else:
        assert ours == theirs


@pytest.mark.node
def test_round_trip_mcap_reader_and_rosbags(tmp_path, wire):
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory
    from rosbags.rosbag2 import Reader
    from rosbags.typesys import Stores, get_typestore

    bag = tmp_path / 'run1'
    steps = _write_bag(bag, wire)
    expected = [(topic, msg, ns) for ns, msgs in steps for topic, msg in msgs]
    mcap_file = bag / 'run1_0.mcap'
    assert mcap_file.is_file()

    # 1. the mcap Python reader, decoding from the embedded ros2msg schemas
    with open(mcap_file, 'rb') as f:
        got = list(make_reader(f, decoder_factories=[DecoderFactory()]).iter_decoded_messages())
    assert [channel.topic for _, channel, _, _ in got] == [e[0] for e in expected]
    for (schema, _, record, decoded), (topic, msg, ns) in zip(got, expected, strict=True):
        assert schema.name == TYPES[topic]
        assert record.publish_time == ns
        _same(msg, decoded)

    # 2. rosbags on the directory (reads metadata.yaml), deserialized with its typesys
    store = get_typestore(Stores.ROS2_JAZZY)
    with Reader(bag) as reader:
        conns = {c.topic: c for c in reader.connections}
        assert {t: c.msgtype for t, c in conns.items()} == TYPES
        assert {t: c.msgcount for t, c in conns.items()} == {t: 4 for t in TYPES}
        ep_qos = conns[topics.EPISODE].ext.offered_qos_profiles[0]
        assert ep_qos.durability.name == 'TRANSIENT_LOCAL' and ep_qos.depth == 1
        rows = list(reader.messages())
        assert [c.topic for c, _, _ in rows] == [e[0] for e in expected]
        assert [t for _, t, _ in rows] == [5_000 + 10 * k + j for k in range(4)
                                           for j in range(4)]
        for (conn, _, raw), (_, msg, _) in zip(rows, expected, strict=True):
            _same(msg, store.deserialize_cdr(raw, conn.msgtype))

    # 3. metadata.yaml: the rosbag2 v9 fields and the counts
    info = yaml.safe_load((bag / 'metadata.yaml').read_text())['rosbag2_bagfile_information']
    assert info['version'] == 9 and info['storage_identifier'] == 'mcap'
    assert info['relative_file_paths'] == ['run1_0.mcap']
    assert info['message_count'] == 16
    assert info['starting_time']['nanoseconds_since_epoch'] == 5_000
    assert info['duration']['nanoseconds'] == 33
    assert info['files'][0]['message_count'] == 16
    counts = {e['topic_metadata']['name']: e['message_count']
              for e in info['topics_with_message_count']}
    assert counts == {t: 4 for t in TYPES}
    hashes = {e['topic_metadata']['name']: e['topic_metadata']['type_description_hash']
              for e in info['topics_with_message_count']}
    assert all(h.startswith('RIHS01_') and len(h) == 71 for h in hashes.values())


@pytest.mark.unit
def test_schema_is_the_full_concatenated_definition(tmp_path):
    from mcap.reader import make_reader
    from rclpy.serialization import serialize_message

    _write_bag(tmp_path / 'b', serialize_message)
    with open(tmp_path / 'b' / 'b_0.mcap', 'rb') as f:
        summary = make_reader(f).get_summary()
    schemas = {s.name: s.data.decode() for s in summary.schemas.values()}
    odom = schemas['nav_msgs/msg/Odometry']
    for dep in ('std_msgs/Header', 'builtin_interfaces/Time', 'geometry_msgs/Pose',
                'geometry_msgs/Vector3', 'geometry_msgs/TwistWithCovariance'):
        assert f'\nMSG: {dep}\n' in odom
    assert odom.count('MSG: geometry_msgs/Vector3') == 1  # each dependency once
    assert all(s.encoding == 'ros2msg' for s in summary.schemas.values())
    chan = next(c for c in summary.channels.values() if c.topic == topics.EPISODE)
    assert chan.message_encoding == 'cdr'
    assert yaml.safe_load(chan.metadata['offered_qos_profiles'])[0]['durability'] == \
        'transient_local'
    assert chan.metadata['topic_type_hash'].startswith('RIHS01_')


@pytest.mark.unit
def test_metadata_is_usable_before_close(tmp_path):
    from rclpy.serialization import serialize_message
    from std_msgs.msg import String

    writer = BagWriter(tmp_path / 'live', flush_every_s=0)
    writer.add_topic(topics.EPISODE, 'std_msgs/msg/String')
    for i in range(3):
        writer.write(topics.EPISODE, serialize_message(String(data=str(i))), 100 + i)
    writer.flush()  # what the periodic refresh does
    info = yaml.safe_load((tmp_path / 'live' / 'metadata.yaml').read_text())
    assert info['rosbag2_bagfile_information']['message_count'] == 3
    # the run is killed here: no close(). The bag reads up to the flushed chunk.
    with pytest.warns(UserWarning, match='before its summary'):
        got = [m.data for m in BagReader(tmp_path / 'live').messages()]
    assert [serialize_message(String(data=str(i))) for i in range(3)] == got
    writer.close()


@pytest.mark.unit
def test_writer_refuses_bad_use(tmp_path):
    (tmp_path / 'full').mkdir()
    (tmp_path / 'full' / 'x').write_text('x')
    with pytest.raises(BagWriteError, match='not empty'):
        BagWriter(tmp_path / 'full')
    writer = BagWriter(tmp_path / 'ok')
    with pytest.raises(BagWriteError, match='was not added'):
        writer.write('/nope', b'\0\1\0\0', 1)
    writer.close()
    with pytest.raises(BagWriteError, match='closed'):
        writer.add_topic('/a', 'std_msgs/msg/String')


@pytest.mark.unit
def test_recording_policy():
    cfg = RecordingConfig(camera_every_train=3, camera_every_eval=1)
    train = [keep_message(cfg, topics.IMAGE, False, i) for i in range(7)]
    assert train == [True, False, False, True, False, False, True]
    assert all(keep_message(cfg, topics.IMAGE, True, i) for i in range(7))
    assert all(keep_message(cfg, topics.STATUS, False, i) for i in range(7))
    none = RecordingConfig(camera_every_train=0)
    assert not any(keep_message(none, topics.CHASE_IMAGE, False, i) for i in range(5))
    assert keep_message(none, topics.LATENT, False, 1)  # the 64-float latent is a scalar topic
    assert not keep_message(RecordingConfig(enabled=False), topics.STATUS, True, 0)
    with pytest.raises(ConfigError, match='>= 0'):
        RecordingConfig(camera_every_train=-1)


def _held(topic, ns, receive_ns=0):
    from curla_trainer.bag.recording import Received

    return Received(topic, b'frame %d' % ns, receive_ns, ns)


@pytest.mark.unit
def test_frame_gate_decides_each_frame_by_the_status_of_its_stamp():
    from curla_trainer.bag.recording import FrameGate

    gate = FrameGate(RecordingConfig(camera_every_train=3, camera_every_eval=1))
    kept = []
    # training steps 0-4, the frame before its status (as the sim publishes them)
    for step in range(5):
        ns = 100 + step
        assert gate.frame(_held(topics.IMAGE, ns)) == []        # held: no status yet
        kept += gate.status(ns, evaluation=False, step=step)
    assert [m.stamp_ns for m in kept] == [100, 103]             # steps 0 and 3
    # evaluation steps 0-2, the status first this time: decided at once
    for step in range(3):
        ns = 200 + step
        assert gate.status(ns, evaluation=True, step=step) == []
        assert gate.frame(_held(topics.IMAGE, ns)) == [_held(topics.IMAGE, ns)]
    # a training step 7 (not kept) and step 3 of another camera stream
    assert gate.status(300, evaluation=False, step=7) == []
    assert gate.frame(_held(topics.IMAGE, 300)) == []
    assert gate.frame(_held(topics.CHASE_IMAGE, 301)) == []
    assert gate.status(301, evaluation=False, step=3) == [_held(topics.CHASE_IMAGE, 301)]
    # a frame whose status never comes is kept once a later status shows it cannot
    assert gate.frame(_held(topics.IMAGE, 400)) == []
    assert gate.status(401, evaluation=False, step=1) == [_held(topics.IMAGE, 400)]
    assert gate.frame(_held(topics.IMAGE, 350)) == [_held(topics.IMAGE, 350)]  # too late
    # ... and so is one still held when the bag closes
    assert gate.frame(_held(topics.IMAGE, 500)) == []
    assert gate.flush() == [_held(topics.IMAGE, 500)] and gate.flush() == []


@pytest.mark.unit
def test_frame_gate_holds_a_bounded_number_of_frames():
    from curla_trainer.bag.recording import FrameGate

    gate = FrameGate(RecordingConfig(camera_every_train=0))
    out = [gate.frame(_held(topics.IMAGE, ns)) for ns in range(FrameGate.MAX_HELD + 2)]
    assert sum(out, []) == [_held(topics.IMAGE, 0), _held(topics.IMAGE, 1)]  # oldest out


def _status(ns, step, evaluation):
    from curla_trainer.bag.synthetic import joint_state

    values = {name: 0.0 for name in topics.STATUS_FIELDS}
    values.update(step=step, eval=float(evaluation), episode=0)
    return joint_state(ns, values)


@pytest.mark.unit
def test_recording_keeps_frames_by_episode_kind_in_receive_order(tmp_path):
    from curla_trainer.bag.recording import Recording
    from curla_trainer.bag.synthetic import TYPES, image, string

    table = [(t, TYPES[t], [LATCHED if t == topics.EPISODE else QosSpec()])
             for t in (topics.IMAGE, topics.STATUS, topics.EPISODE)]
    recording = Recording(tmp_path / 'b', table,
                          RecordingConfig(camera_every_train=2, camera_every_eval=1))
    pixels = np.zeros((2, 3, 3), np.uint8)
    wall = 1_700_000_000_000_000_000
    episodes = [(False, 5), (True, 3), (False, 3)]   # (evaluation, steps)
    ns = 1_000_000_000
    for evaluation, steps in episodes:
        for step in range(steps):
            recording.record(topics.IMAGE, image(ns, pixels), wall + ns)
            recording.record(topics.STATUS, _status(ns, step, evaluation), wall + ns + 1)
            ns += 50_000_000
        recording.record(topics.EPISODE, string('{"episode": 0}'), wall + ns)
    recording.record(topics.IMAGE, image(ns, pixels), wall + ns)   # its status never came
    recording.close()

    got = list(BagReader(tmp_path / 'b').messages())
    t = [1_000_000_000 + 50_000_000 * i for i in range(12)]
    images = [m.publish_time_ns for m in got if m.topic == topics.IMAGE]
    # training steps 0, 2, 4; every evaluation frame; training steps 0, 2; the last, kept
    assert images == [t[0], t[2], t[4], t[5], t[6], t[7], t[8], t[10], t[11]]
    assert recording.received == {topics.IMAGE: 12, topics.STATUS: 11, topics.EPISODE: 3}
    # a held frame is written before its status, with its own receive time: file order
    # stays receive order
    assert [m.log_time_ns for m in got] == sorted(m.log_time_ns for m in got)
    assert [m.publish_time_ns for m in got if m.topic == topics.EPISODE] == [t[4], t[7], t[10]]


@pytest.mark.unit
def test_two_workers_frames_are_each_judged_by_their_own_workers_status(tmp_path):
    # The bag of `curla train --workers 2`: both sims stamp the same instants, worker 0
    # evaluates while worker 1 trains; each frame goes by its own worker's status.
    from curla_trainer.bag.recording import Recording
    from curla_trainer.bag.synthetic import TYPES, image

    def w(k, name):
        return topics.scoped(name, topics.worker_namespace(k, 2))

    table = [(w(k, t), TYPES[t], [QosSpec()]) for k in (0, 1)
             for t in (topics.IMAGE, topics.STATUS)]
    recording = Recording(tmp_path / 'b', table,
                          RecordingConfig(camera_every_train=2, camera_every_eval=1))
    assert sorted(recording.gates) == [0, 1]
    pixels = np.zeros((2, 3, 3), np.uint8)
    wall = 1_700_000_000_000_000_000
    ns = 1_000_000_000
    for step in range(4):
        # worker 1's frame and status arrive between worker 0's frame and its status
        recording.record(w(0, topics.IMAGE), image(ns, pixels), wall + 4 * step)
        recording.record(w(1, topics.IMAGE), image(ns, pixels), wall + 4 * step + 1)
        recording.record(w(1, topics.STATUS), _status(ns, step, False), wall + 4 * step + 2)
        recording.record(w(0, topics.STATUS), _status(ns, step, True), wall + 4 * step + 3)
        ns += 50_000_000
    recording.close()
    got = list(BagReader(tmp_path / 'b').messages())
    steps = {k: [(m.publish_time_ns - 1_000_000_000) // 50_000_000 for m in got
                 if m.topic == w(k, topics.IMAGE)] for k in (0, 1)}
    assert steps == {0: [0, 1, 2, 3], 1: [0, 2]}   # evaluation: all; training: every 2nd
    # a held frame is written when its status comes: each worker's messages stay in
    # receive order (another worker's may come between a frame and its write)
    for k in (0, 1):
        times = [m.log_time_ns for m in got if topics.worker_topic(m.topic)[0] == k]
        assert times == sorted(times) and len(times) == 4 + len(steps[k])


@pytest.mark.unit
def test_recorded_topics_are_todays_with_one_worker_and_each_workers_with_several():
    from curla_trainer.bag.policy import recorded_topic_names

    one = ['/clock', '/camera/image_raw', '/camera/camera_info', '/odom', '/vehicle/status',
           '/collision', '/vae/latent', '/vehicle/control', '/trainer/reward',
           '/trainer/episode', '/agent/metrics']
    assert recorded_topic_names(False) == one
    assert recorded_topic_names(True, 1) == [*one, '/camera/chase/image_raw']
    two = recorded_topic_names(True, 2)
    assert two[:9] == ['/w0' + t for t in one[:9]]
    assert two[9:18] == ['/w1' + t for t in one[:9]]
    assert two[18:] == ['/trainer/episode', '/agent/metrics', '/w0/camera/chase/image_raw',
                        '/w1/camera/chase/image_raw']
    # a topic's worker and its own name back, for every one of them
    assert [topics.worker_topic(t) for t in (two[8], two[17], two[18])] == [
        (0, topics.REWARD), (1, topics.REWARD), (None, topics.EPISODE)]
    assert topics.worker_topic(topics.STATUS) == (0, topics.STATUS)
    for name in ('/w1/trainer/episode', '/wx/vehicle/status', '/w01/vehicle/status', '/w1'):
        assert topics.worker_topic(name) == (None, name)
    cfg = RecordingConfig(camera_every_train=3)
    assert not keep_message(cfg, '/w1/camera/image_raw', False, 1)
    assert keep_message(cfg, '/w1/camera/image_raw', False, 3)
    assert keep_message(cfg, '/w1/vehicle/status', False, 1)


@pytest.mark.node
def test_recorder_node_writes_received_bytes(tmp_path, ros):
    from rclpy.serialization import deserialize_message
    from sensor_msgs.msg import Image, JointState
    from std_msgs.msg import String

    from curla_sim.ros.common import LATCHED_QOS, LOCKSTEP_QOS, named_values, stamp_from_ns
    from curla_trainer.ros.recorder import BagRecorder

    pub_node = ros.node('pub')
    rec_node = ros.node('rec')
    recorder = BagRecorder(
        rec_node, tmp_path / 'rec',
        [(topics.IMAGE, Image, LOCKSTEP_QOS), (topics.STATUS, JointState, LOCKSTEP_QOS),
         (topics.EPISODE, String, LATCHED_QOS)],
        RecordingConfig(camera_every_train=2, camera_every_eval=1),
    )
    img_pub = pub_node.create_publisher(Image, topics.IMAGE, LOCKSTEP_QOS)
    status_pub = pub_node.create_publisher(JointState, topics.STATUS, LOCKSTEP_QOS)
    ep_pub = pub_node.create_publisher(String, topics.EPISODE, LATCHED_QOS)
    ros.spin_until(lambda: img_pub.get_subscription_count() >= 1
                   and status_pub.get_subscription_count() >= 1)
    sent = []

    def publish(k, step, evaluation):
        stamp = stamp_from_ns(1_000_000 * (k + 1))
        img = Image(height=1, width=2, encoding='mono8', step=2, data=bytes([k, k + 1]))
        img.header.stamp = stamp
        img_pub.publish(img)
        status_pub.publish(named_values(stamp, {'step': step, 'eval': float(evaluation)}))
        sent.append((evaluation, img, 1_000_000 * (k + 1)))
        count = recorder.received.get(topics.STATUS, 0)
        ros.spin_until(lambda: recorder.received.get(topics.STATUS, 0) != count
                       and recorder.received.get(topics.IMAGE, 0) == k + 1, timeout=2)

    for k in range(5):
        publish(k, k, False)
    for k in range(5, 8):
        publish(k, k - 5, True)
    ep_pub.publish(String(data='{"episode": 0}'))
    ros.spin_until(lambda: recorder.writer._topics[topics.EPISODE].count > 0, timeout=2)
    recorder.close()

    got = list(BagReader(tmp_path / 'rec').messages())
    images = [m for m in got if m.topic == topics.IMAGE]
    # training steps 0, 2, 4 of the first episode, then every eval frame
    want = [sent[i] for i in (0, 2, 4, 5, 6, 7)]
    # Compare decoded messages: CDR padding bytes are not initialised, so raw bytes of the
    # same message can differ between serialize_message and what the middleware sent.
    decoded = [deserialize_message(m.data, Image) for m in images]
    assert [(bytes(d.data), d.header.stamp.nanosec, d.encoding) for d in decoded] == [
        (bytes(w[1].data), w[1].header.stamp.nanosec, w[1].encoding) for w in want]
    assert [m.publish_time_ns for m in images] == [w[2] for w in want]
    episode = [m for m in got if m.topic == topics.EPISODE]
    assert len(episode) == 1 and episode[0].publish_time_ns == 8_000_000  # the latest stamp
    assert all(abs(m.log_time_ns - time.time_ns()) < 60e9 for m in got)  # wall receive time
    # metadata keeps the topic's QoS (the recorder itself listens with a deeper queue)
    qos = BagReader(tmp_path / 'rec').topics[topics.EPISODE].qos
    assert qos == (QosSpec(durability='transient_local', depth=1),)


@pytest.mark.unit
@pytest.mark.parametrize('frame_id', ['', 'a', 'ab', 'abc', 'base_link'])
def test_fast_joint_state_reader_matches_schema_decoder(frame_id):
    from mcap.records import Schema
    from mcap_ros2.decoder import DecoderFactory

    from curla_sim.ros.common import values_of
    from curla_trainer.bag.cdr import joint_state_values
    from curla_trainer.bag.msgdef import message_definition
    from curla_trainer.bag.synthetic import encode

    type_name = 'sensor_msgs/msg/JointState'
    names = ['x', 'speed_kmh', 'collision_intensity', 'd'][: 1 + len(frame_id) % 4]
    data = encode(type_name, {
        'header': {'stamp': {'sec': 12, 'nanosec': 345}, 'frame_id': frame_id},
        'name': names, 'position': [0.1 * i - 3.0 for i in range(len(names))],
        'velocity': [9.0], 'effort': []})
    schema = Schema(id=1, name=type_name, encoding='ros2msg',
                    data=message_definition(type_name).encode())
    ref = DecoderFactory().decoder_for('cdr', schema)(data)
    stamp, values = joint_state_values(data)
    assert stamp == 12_000_000_345
    assert values == values_of(ref)
    assert list(values) == names
