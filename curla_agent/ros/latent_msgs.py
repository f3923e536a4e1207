"""Message mapping of the encoder: camera Image (rgb8) in, latent Image (32FC1) out.

The camera image is built by curla_sim.ros.convert.image_msg (the sim's).

Latent message (topics.LATENT): `sensor_msgs/Image` with encoding '32FC1', height 1,
width z_dim, step 4 * z_dim, is_bigendian 0, data = the latent mean as little-endian
float32 bytes, header copied from the camera image (same stamp, same frame_id).
"""

import numpy as np
from sensor_msgs.msg import Image

from curla_agent.errors import CurlaAgentError

LATENT_ENCODING = '32FC1'
CAMERA_ENCODING = 'rgb8'


class ImageMessageError(CurlaAgentError, ValueError):
    """An Image message does not have the layout the encoder needs.

    `reason` names the problem in a word or two (a node counts drops by it): 'wrong
    encoding', 'wrong size', 'malformed' (row step, byte order), 'truncated' (data length).
    """

    def __init__(self, detail: str, reason: str = 'malformed'):
        super().__init__(detail)
        self.reason = reason


def image_to_array(msg: Image, shape: tuple[int, int, int]) -> np.ndarray:
    """rgb8 Image -> read-only uint8 view (H, W, 3); raise ImageMessageError on any mismatch."""
    height, width, _ = shape
    if msg.encoding != CAMERA_ENCODING:
        raise ImageMessageError(f'encoding {msg.encoding!r}, expected {CAMERA_ENCODING!r}',
                                'wrong encoding')
    if msg.height != height or msg.width != width:
        raise ImageMessageError(f'size {msg.width}x{msg.height}, expected {width}x{height}',
                                'wrong size')
    if msg.step != width * 3:
        raise ImageMessageError(f'step {msg.step}, expected {width * 3} (packed rows)')
    data = np.frombuffer(msg.data, np.uint8)
    if data.size != height * width * 3:
        raise ImageMessageError(f'{data.size} data bytes, expected {height * width * 3}',
                                'truncated')
    return data.reshape(shape)


def latent_msg(latent: np.ndarray, header) -> Image:
    """float32 (z,) -> 32FC1 Image 1 x z with the given header."""
    msg = Image()
    msg.header = header
    msg.height, msg.width = 1, int(latent.shape[0])
    msg.encoding = LATENT_ENCODING
    msg.is_bigendian = 0
    msg.step = 4 * msg.width
    msg.data = np.ascontiguousarray(latent, '<f4').tobytes()
    return msg


def latent_from_msg(msg: Image) -> np.ndarray:
    """32FC1 Image 1 x z -> float32 (z,) (the agent's side); ImageMessageError if malformed."""
    if msg.encoding != LATENT_ENCODING:
        raise ImageMessageError(f'latent encoding {msg.encoding!r}, expected '
                                f'{LATENT_ENCODING!r}', 'wrong encoding')
    if msg.height != 1 or msg.step != 4 * msg.width or msg.is_bigendian:
        raise ImageMessageError(f'latent is {msg.width}x{msg.height} step {msg.step} '
                                f'big-endian {msg.is_bigendian}; expected z x 1, step 4 z, '
                                'little-endian')
    if len(msg.data) != 4 * msg.width:
        raise ImageMessageError(f'latent has {len(msg.data)} bytes, width {msg.width} needs '
                                f'{4 * msg.width}', 'truncated')
    return np.frombuffer(msg.data, '<f4')


def agent_latent(msg: Image, z_dim: int) -> np.ndarray:
    """The agent's check of a latent: z_dim finite float32 (a copy); ImageMessageError else."""
    latent = latent_from_msg(msg)
    if latent.size != z_dim:
        raise ImageMessageError(f'latent has {latent.size} values, expected {z_dim}',
                                'wrong size')
    if not np.isfinite(latent).all():
        raise ImageMessageError(f'latent has {int((~np.isfinite(latent)).sum())} NaN or inf',
                                'not finite')
    return latent.copy()
