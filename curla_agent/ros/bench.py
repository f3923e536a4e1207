"""`curla vae bench`: the encoder node's work per image, timed (messages included)."""

import time

import numpy as np

from curla_agent.ros.latent_msgs import image_to_array, latent_msg
from curla_agent.vae.encoder import Encoder
from curla_sim.ros.common import stamp_from_ns
from curla_sim.ros.convert import image_msg


def bench_encode(encoder: Encoder, iterations: int = 1000, warmup: int = 50) -> dict:
    """Batch-1 latency of the node's work: build Image, to ndarray, encode, build latent."""
    rng = np.random.default_rng(0)
    frames = rng.integers(0, 256, (8, *encoder.shape), dtype=np.uint8)
    total, encode_only = [], []
    for i in range(warmup + iterations):
        frame = frames[i % len(frames)]
        t0 = time.perf_counter()
        msg = image_msg(stamp_from_ns(i), frame)
        image = image_to_array(msg, encoder.shape)
        t1 = time.perf_counter()
        latent = encoder(image)
        t2 = time.perf_counter()
        latent_msg(latent, msg.header)
        t3 = time.perf_counter()
        if i >= warmup:
            total.append(t3 - t0)
            encode_only.append(t2 - t1)
    total_ms = np.array(total) * 1e3
    enc_ms = np.array(encode_only) * 1e3
    return {'encode_ms_p50': float(np.percentile(total_ms, 50)),
            'encode_ms_p99': float(np.percentile(total_ms, 99)),
            'encode_ms_mean': float(total_ms.mean()),
            'network_only_ms_p50': float(np.percentile(enc_ms, 50)),
            'iterations': iterations}
