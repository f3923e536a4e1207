"""`curla bag export`: one episode's camera stream as a GIF or MP4 a person can watch.

Frames are the recorded dashboard camera (and the chase view beside it when the bag has
one), upscaled, with a one-line overlay per frame: episode, speed, laps, step reward and
return so far, taken from the status and reward of the same stamp.
"""

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from curla_sim.ros import topics
from curla_trainer.bag.analyze import EpisodeAnalysis, analyze_steps, read_steps
from curla_trainer.bag.reader import BagError, BagReader

CAMERA_STREAMS = (topics.IMAGE, topics.CHASE_IMAGE)
"""Streams shown side by side, dashboard first."""


@dataclass(frozen=True)
class ExportResult:
    """What was written."""

    path: Path
    frames: int
    fps: float
    topics: tuple[str, ...]
    """The bag's camera topics the frames came from."""


def image_array(msg) -> np.ndarray:
    """A decoded sensor_msgs/Image as an (h, w, 3) uint8 RGB array, for showing it.

    The bag tools' one image reader. It takes any common encoding and padded rows, as a
    foreign bag may have them; the encoder's input check (latent_msgs.image_to_array)
    refuses both, because the lockstep graph only ever carries packed rgb8 of one size.
    """
    h, w, step = int(msg.height), int(msg.width), int(msg.step)
    data = np.frombuffer(bytes(msg.data), np.uint8)
    encoding = msg.encoding.lower()
    channels = {'rgb8': 3, 'bgr8': 3, 'rgba8': 4, 'bgra8': 4, 'mono8': 1}.get(encoding)
    if channels is None:
        raise BagError(f'cannot export image encoding {msg.encoding!r}; '
                       'supported: rgb8, bgr8, rgba8, bgra8, mono8')
    if data.size < h * step:
        raise BagError(f'image of {data.size} bytes is smaller than height x step = {h * step}')
    rows = data[: h * step].reshape(h, step)[:, : w * channels]
    pixels = rows.reshape(h, w, channels)
    if channels == 1:
        return np.repeat(pixels, 3, axis=2)
    if encoding.startswith('bgr'):
        pixels = pixels[..., 2::-1]
    return np.ascontiguousarray(pixels[..., :3])


def _compose(frames: list[np.ndarray]) -> np.ndarray:
    """Side by side, each scaled to the first one's height (nearest neighbour)."""
    height = frames[0].shape[0]
    out = []
    for f in frames:
        if f.shape[0] != height:
            rows = (np.arange(height) * f.shape[0] / height).astype(int)
            width = max(1, round(f.shape[1] * height / f.shape[0]))
            cols = (np.arange(width) * f.shape[1] / width).astype(int)
            f = f[rows][:, cols]
        out.append(f)
    return np.concatenate(out, axis=1)


def _overlay(image, text: str):
    from PIL import ImageDraw

    draw = ImageDraw.Draw(image)
    box = draw.textbbox((0, 0), text)
    draw.rectangle((0, 0, box[2] + 6, box[3] + 4), fill=(0, 0, 0))
    draw.text((3, 2), text, fill=(255, 255, 255))
    return image


def find_episode(reader: BagReader, episode: int, worker: int | None = None
                 ) -> EpisodeAnalysis:
    """Episode `episode` of the bag, numbered as `curla bag analyze` numbers it.

    That is the trainer's number; with several workers an episode is one worker's, and
    `worker` picks among equal numbers.
    A graph restarted from a checkpoint redoes the episodes after it: the last run's is the
    one metrics.csv has, and the one given.
    """
    steps, summaries = read_steps(reader)
    analyses = analyze_steps(steps, summaries)
    found = [a for a in analyses if a.record.episode == episode
             and (worker is None or a.record.worker == worker)]
    if not found:
        numbers = sorted({a.record.episode for a in analyses
                          if worker is None or a.record.worker == worker})
        whose = '' if worker is None else f' of worker {worker}'
        raise BagError(f'episode {episode}{whose} is not in {reader.path}; it has episodes '
                       f'{numbers[0]}..{numbers[-1]}' if numbers else
                       f'{reader.path} has no episodes{whose} (no joined status and reward '
                       'messages)')
    if len({a.record.worker for a in found}) > 1:
        raise BagError(f'episode {episode} is in the bag for workers '
                       f'{sorted({a.record.worker for a in found})} (episodes the run ended '
                       "during keep their sim's number): pick one with --worker K")
    return found[-1]


def export_episode(path, episode: int, out, fps: float = 0.0, scale: int = 3,
                   overlay: bool = True, chase_only: bool = False,
                   max_seconds: float = 0.0, stride: int = 1,
                   start_seconds: float = 0.0, worker: int | None = None) -> ExportResult:
    """Write episode `episode`'s frames to `out` (.gif or .mp4).

    `episode` is numbered as `curla bag analyze` numbers it (`find_episode`); its frames are
    its worker's camera (/w<k>/camera/image_raw in a bag of several workers).
    `chase_only` shows the chase view alone (when the bag has it), `start_seconds` skips
    that many sim seconds of the episode, `max_seconds` keeps that many from there (0 =
    all) and `stride` every stride-th frame: a short clip for a README.
    """
    from PIL import Image

    out = Path(out)
    suffix = out.suffix.lower()
    if suffix not in ('.gif', '.mp4'):
        raise BagError(f'cannot export to {out.name}: the file must end in .gif or .mp4')
    if scale < 1:
        raise BagError(f'--scale must be an integer >= 1, got {scale}')
    reader = BagReader(path)
    found = find_episode(reader, episode, worker)
    group = found.steps
    # The worker's own camera topics: namespaced in a bag of several workers.
    namespaced = {topics.scoped(t, f'/w{found.record.worker}'): t for t in CAMERA_STREAMS}
    cameras = (namespaced if any(t in reader.topics for t in namespaced)
               else {t: t for t in CAMERA_STREAMS})
    info = {}
    total = 0.0
    for s in group:
        total += s.reward.get('reward', 0.0) if s.reward.get('step', 1.0) else 0.0
        info[s.stamp_ns] = (s.status, s.reward, total)
    lo, hi = group[0].stamp_ns, group[-1].stamp_ns
    lo = min(hi, lo + int(start_seconds * 1e9))
    if max_seconds > 0:
        hi = min(hi, lo + int(max_seconds * 1e9))
    if stride < 1:
        raise BagError(f'stride must be an integer >= 1, got {stride}')
    frames: dict[int, dict[str, np.ndarray]] = {}
    present = set()
    for msg, decoded in reader.scan(decode=tuple(cameras), topics=tuple(cameras),
                                    keep=lambda m: lo <= m.publish_time_ns <= hi):
        stamp = int(decoded.header.stamp.sec) * 1_000_000_000 + int(decoded.header.stamp.nanosec)
        frames.setdefault(stamp, {})[cameras[msg.topic]] = image_array(decoded)
        present.add(cameras[msg.topic])
    # a frame needs the dashboard image; the chase view joins it when it has the same stamp
    stamps = sorted(s for s, f in frames.items() if topics.IMAGE in f or
                    topics.IMAGE not in present)
    if not stamps:
        raise BagError(f'episode {episode} has no camera frames in {path} (training '
                       'episodes keep every Nth frame; see RecordingConfig.camera_every_train)')
    streams = tuple(t for t in CAMERA_STREAMS if t in present)
    if chase_only and topics.CHASE_IMAGE in present:
        streams = (topics.CHASE_IMAGE,)
        stamps = sorted(s for s, f in frames.items() if topics.CHASE_IMAGE in f)
    stamps = stamps[::stride]
    if fps <= 0:
        gaps = np.diff(stamps)
        fps = 1e9 / float(np.median(gaps)) if len(gaps) else 10.0
    kind = 'eval' if group[0].status.get('eval', 0.0) else 'train'
    images = []
    for stamp in stamps:
        parts = [frames[stamp][t] for t in streams if t in frames[stamp]]
        pixels = _compose(parts)
        if scale > 1:
            pixels = np.repeat(np.repeat(pixels, scale, axis=0), scale, axis=1)
        image = Image.fromarray(pixels)
        if overlay and stamp in info:
            status, reward, ret = info[stamp]
            text = (f'ep {episode} {kind}  {status.get("speed_kmh", 0.0):5.1f} km/h  '
                    f'laps {status.get("laps", 0.0):.2f}  r {reward.get("reward", 0.0):+.2f}  '
                    f'R {ret:.1f}')
            image = _overlay(image, text)
        images.append(image)
    out.parent.mkdir(parents=True, exist_ok=True)
    if suffix == '.gif':
        images[0].save(out, save_all=True, append_images=images[1:],
                       duration=max(20, round(1000 / fps)), loop=0)
    else:
        _write_mp4(out, images, fps)
    return ExportResult(out, len(images), fps,
                        tuple(name for name, base in cameras.items() if base in streams))


def _write_mp4(out: Path, images, fps: float) -> None:
    import imageio.v2 as imageio

    # yuv420p needs even sizes; pad by repeating the last row / column
    with imageio.get_writer(out, fps=fps, codec='libx264', quality=7, macro_block_size=2,
                            pixelformat='yuv420p') as writer:
        for image in images:
            pixels = np.asarray(image)
            h, w = pixels.shape[:2]
            pixels = np.pad(pixels, ((0, h % 2), (0, w % 2), (0, 0)), mode='edge')
            writer.append_data(pixels)
