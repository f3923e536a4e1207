import numpy as np
import pytest
import torch
from rclpy.parameter import Parameter
from sensor_msgs.msg import Image

from curla_agent.ros.bench import bench_encode
from curla_agent.ros.encoder_node import EncoderNode
from curla_agent.ros.latent_msgs import latent_from_msg
from curla_agent.vae import weights_io
from curla_agent.vae.config import VAEConfig
from curla_agent.vae.encoder import load_encoder
from curla_agent.vae.model import VAE
from curla_sim.ros import topics
from curla_sim.ros.common import LOCKSTEP_QOS, ns_from_stamp, stamp_from_ns
from curla_sim.ros.convert import image_msg

torch.set_num_threads(1)
Z = 8


@pytest.fixture
def weights(tmp_path):
    torch.manual_seed(0)
    model = VAE(VAEConfig(filters=(4, 4, 4, 4), z_dim=Z))   # real 80x160 input, tiny width
    return weights_io.export(model, tmp_path)['encoder']


@pytest.fixture
def graph(ros, weights):
    encoder = ros.add(EncoderNode(context=ros.context, parameter_overrides=[
        Parameter('weights', value=str(weights)), Parameter('threads', value=1)]))
    probe = ros.node('probe')
    received = []
    probe.create_subscription(Image, topics.LATENT, received.append, LOCKSTEP_QOS)
    pub = probe.create_publisher(Image, topics.IMAGE, LOCKSTEP_QOS)
    assert ros.spin_until(lambda: pub.get_subscription_count() > 0
                          and encoder._pub.get_subscription_count() > 0)
    return encoder, pub, received, ros.spin_until


def _frame(seed):
    return np.random.default_rng(seed).integers(0, 256, (80, 160, 3), dtype=np.uint8)


@pytest.mark.node
def test_image_in_latent_out_same_stamp(graph, weights):
    _, pub, received, spin_until = graph
    frame = _frame(1)
    msg = image_msg(stamp_from_ns(0), frame)
    msg.header.stamp = stamp_from_ns(5_123_456_789)
    msg.header.frame_id = 'camera'
    pub.publish(msg)
    assert spin_until(lambda: len(received) == 1)
    out = received[0]
    assert ns_from_stamp(out.header.stamp) == 5_123_456_789
    assert (out.encoding, out.height, out.width, out.step) == ('32FC1', 1, Z, 4 * Z)
    expected = load_encoder(path=weights)(frame)
    np.testing.assert_array_equal(latent_from_msg(out), expected)


@pytest.mark.node
def test_bad_images_are_dropped_and_the_node_keeps_answering(graph):
    encoder, pub, received, spin_until = graph
    good = image_msg(stamp_from_ns(0), _frame(2))
    bgr = image_msg(stamp_from_ns(0), _frame(2))
    bgr.encoding = 'bgr8'
    small = image_msg(stamp_from_ns(0), _frame(2)[:40])
    short = image_msg(stamp_from_ns(0), _frame(2))
    short.data = bytes(short.data)[:-3]
    padded = image_msg(stamp_from_ns(0), _frame(2))
    padded.step = 160 * 3 + 4
    for i, bad in enumerate((bgr, small, short, padded)):
        bad.header.stamp = stamp_from_ns(i)
        pub.publish(bad)
    assert spin_until(lambda: encoder.dropped == 4)
    spin_until(lambda: bool(received), timeout=0.3)
    assert received == []
    good.header.stamp = stamp_from_ns(99)
    pub.publish(good)
    assert spin_until(lambda: len(received) == 1)
    assert ns_from_stamp(received[0].header.stamp) == 99


@pytest.mark.unit
def test_bench_reports_percentiles(weights):
    figures = bench_encode(load_encoder(path=weights), iterations=20, warmup=2)
    assert figures['iterations'] == 20
    assert 0 < figures['network_only_ms_p50'] <= figures['encode_ms_p50']
    assert figures['encode_ms_p50'] <= figures['encode_ms_p99']


@pytest.mark.unit
def test_bench_command_times_each_thread_count_and_leads_with_the_fastest(weights, capsys):
    import json

    from curla_trainer.cli import main

    assert main(['vae', 'bench', '--weights', str(weights), '--threads', '1', '2',
                 '--iterations', '10', '--json']) == 0
    figures = json.loads(capsys.readouterr().out)
    assert sorted(figures['by_threads']) == ['1', '2']
    fastest = min(figures['by_threads'].items(), key=lambda kv: kv[1]['encode_ms_p50'])
    assert figures['threads'] == int(fastest[0])
    assert figures['encode_ms_p50'] == pytest.approx(fastest[1]['encode_ms_p50'], abs=1e-3)
    with pytest.raises(SystemExit, match='--threads must be >= 1'):
        main(['vae', 'bench', '--weights', str(weights), '--threads', '0'])


@pytest.mark.node
def test_parameters_are_fixed_once_loaded_and_duplicates_are_dropped(graph):
    encoder, pub, received, spin_until = graph
    result = encoder.set_parameters([Parameter('target', value='rgb')])[0]
    assert not result.successful and 'fixed once the encoder is loaded' in result.reason
    frame = image_msg(stamp_from_ns(0), _frame(3))
    frame.header.stamp = stamp_from_ns(7)
    pub.publish(frame)
    pub.publish(frame)  # the same stamp again: encoded once
    assert spin_until(lambda: encoder.drops.counts.get('image duplicate') == 1)
    assert spin_until(lambda: len(received) == 1)
    spin_until(lambda: len(received) > 1, timeout=0.3)
    assert len(received) == 1 and encoder.drops.summary() == 'dropped: image duplicate 1'
