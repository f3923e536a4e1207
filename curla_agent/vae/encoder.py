"""Batch-1 inference: one uint8 camera frame -> the float32 latent mean the agent sees.

Two backends run the same weights (the torch state dict of `ConvEncoder`):

- `onnxruntime` (default): the conv stack and the mean head rebuilt as an ONNX graph in
  memory, with the uint8 -> [0, 1] float, HWC -> CHW conversion inside the graph: faster
  than torch on one thread (`curla vae bench`; figures in docs/vae.md); outputs agree to
  1e-5 (tested).
- `torch`: the module itself, the reference.
"""

import warnings
from dataclasses import dataclass
from enum import Enum
from pathlib import Path

import numpy as np
import torch

from curla_agent.errors import CurlaAgentError
from curla_agent.vae.config import Target, VAEConfig
from curla_agent.vae.model import ConvEncoder
from curla_agent.vae.weights_io import read, shipped_path
from curla_sim.configtools import coerce_fields, parse_enum

# Frames arrive as read-only views of message buffers (np.frombuffer); the encoder only
# reads them, so torch's warning about non-writable arrays does not apply.
warnings.filterwarnings('ignore', message='The given NumPy array is not writable')


class EncoderInputError(CurlaAgentError, ValueError):
    """An image is not uint8 (height, width, 3) at the encoder's size."""


class Backend(Enum):
    """What runs the encoder's network."""

    ONNXRUNTIME = 'onnxruntime'
    TORCH = 'torch'


def onnx_model(encoder: ConvEncoder, cfg: VAEConfig):
    """The mean path of `encoder` as an ONNX model: uint8 (H, W, 3) RGB -> float32 (1, z).

    Cast, scale by 1/255, transpose to (1, 3, H, W), then each Conv + Relu of the stack,
    Flatten and the mean head as a Gemm: the same arithmetic as `ConvEncoder`.
    """
    import onnx
    from onnx import TensorProto, helper, numpy_helper

    def tensor(name: str, value) -> onnx.TensorProto:
        array = value.detach().float().numpy() if isinstance(value, torch.Tensor) else value
        return numpy_helper.from_array(np.ascontiguousarray(array, np.float32), name)

    h, w = cfg.image_height, cfg.image_width
    inits = [tensor('scale', np.array(1.0 / 255.0, np.float32)),
             numpy_helper.from_array(np.array([1, h, w, 3], np.int64), 'nhwc')]
    nodes = [
        helper.make_node('Cast', ['image'], ['image_f'], to=TensorProto.FLOAT),
        helper.make_node('Mul', ['image_f', 'scale'], ['image_01']),
        helper.make_node('Reshape', ['image_01', 'nhwc'], ['image_nhwc']),
        helper.make_node('Transpose', ['image_nhwc'], ['x0'], perm=[0, 3, 1, 2]),
    ]
    convs = [m for m in encoder.convs if isinstance(m, torch.nn.Conv2d)]
    for i, conv in enumerate(convs):
        inits += [tensor(f'conv{i}_w', conv.weight), tensor(f'conv{i}_b', conv.bias)]
        nodes += [
            helper.make_node('Conv', [f'x{i}', f'conv{i}_w', f'conv{i}_b'], [f'c{i}'],
                             kernel_shape=list(conv.kernel_size), strides=list(conv.stride)),
            helper.make_node('Relu', [f'c{i}'], [f'x{i + 1}']),
        ]
    inits += [tensor('mu_w', encoder.fc_mu.weight), tensor('mu_b', encoder.fc_mu.bias)]
    nodes += [helper.make_node('Flatten', [f'x{len(convs)}'], ['flat'], axis=1),
              helper.make_node('Gemm', ['flat', 'mu_w', 'mu_b'], ['mu'], transB=1)]
    graph = helper.make_graph(
        nodes, 'curla_encoder_mean',
        [helper.make_tensor_value_info('image', TensorProto.UINT8, [h, w, 3])],
        [helper.make_tensor_value_info('mu', TensorProto.FLOAT, [1, cfg.z_dim])], inits)
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid('', 17)])
    onnx.checker.check_model(model)
    return model


def _ort_session(encoder: ConvEncoder, cfg: VAEConfig, threads: int | None):
    import onnxruntime as ort

    options = ort.SessionOptions()
    options.intra_op_num_threads = threads or 1
    options.inter_op_num_threads = 1
    options.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
    # Idle pool threads must sleep, not spin: the other nodes need the other core.
    options.add_session_config_entry('session.intra_op.allow_spinning', '0')
    return ort.InferenceSession(onnx_model(encoder, cfg).SerializeToString(), options,
                                providers=['CPUExecutionProvider'])


class Encoder:
    """The posterior mean mu(x) of a trained encoder (the log-variance head is not run)."""

    def __init__(self, encoder: ConvEncoder, cfg: VAEConfig, threads: int | None = 1,
                 backend: 'Backend | str' = Backend.ONNXRUNTIME):
        self.cfg = cfg
        self.backend = parse_enum(Backend, backend)
        self.shape = (cfg.image_height, cfg.image_width, 3)
        encoder = encoder.eval()
        if self.backend is Backend.ONNXRUNTIME:
            self._session = _ort_session(encoder, cfg, threads)
        else:
            if threads is not None:
                torch.set_num_threads(threads)  # process-wide: batch 1 is fastest on one
            self._convs = encoder.convs
            self._fc_mu = encoder.fc_mu

    @property
    def z_dim(self) -> int:
        """Length of the latent vector."""
        return self.cfg.z_dim

    def check(self, image: np.ndarray) -> None:
        """Raise EncoderInputError unless image is uint8 of self.shape."""
        if image.dtype != np.uint8 or image.shape != self.shape:
            raise EncoderInputError(f'image is {image.dtype} {image.shape}; '
                                    f'expected uint8 {self.shape} RGB')

    def __call__(self, image: np.ndarray) -> np.ndarray:
        """uint8 (H, W, 3) RGB -> float32 (z_dim,) latent mean."""
        self.check(image)
        if self.backend is Backend.ONNXRUNTIME:
            return self._session.run(None, {'image': np.ascontiguousarray(image)})[0][0]
        with torch.inference_mode():
            x = torch.from_numpy(image).permute(2, 0, 1).unsqueeze(0).float().div_(255.0)
            return self._fc_mu(torch.flatten(self._convs(x), 1))[0].numpy()


def load_encoder(target: 'Target | str' = Target.SEGMENTATION, path: Path | None = None,
                 threads: int | None = 1,
                 backend: 'Backend | str' = Backend.ONNXRUNTIME) -> Encoder:
    """Encoder from a weights file (default: the shipped one of `target`) on the CPU.

    With `path`, the file's own config decides the target.
    """
    payload = read(path or shipped_path(target, 'encoder'))
    cfg = VAEConfig.from_dict(payload['config'])
    module = ConvEncoder(cfg)
    module.load_state_dict({k: v.float() for k, v in payload['state_dict'].items()})
    return Encoder(module, cfg, threads, backend)


@dataclass(frozen=True)
class EncoderParams:
    """Which encoder `load_encoder` loads: the `curla_encoder` section of curla.yaml."""

    target: Target = Target.SEGMENTATION
    """Which shipped weights: segmentation (the reference code's target) or rgb (the paper)."""
    weights: str = ''
    """An encoder .pt file ('' = the shipped weights of `target`; a file's own config decides
    the target)."""
    threads: int = 1
    """Torch / onnxruntime threads."""
    backend: Backend = Backend.ONNXRUNTIME
    """What runs the network: onnxruntime (the faster, bench/README.md) or torch."""

    def __post_init__(self):
        coerce_fields(self)

    def load(self) -> Encoder:
        """The encoder these parameters name."""
        return load_encoder(self.target, self.weights or None, threads=self.threads,
                            backend=self.backend)
