"""`curla bag export`: an episode's frames as a GIF / MP4 with the right frame count."""

import subprocess
import sys

import numpy as np
import pytest
from PIL import Image

from curla_trainer.bag.export import export_episode
from curla_trainer.bag.reader import BagError
from curla_trainer.bag.synthetic import synthetic_run, write_run_bag


@pytest.fixture(scope='module')
def bags(tmp_path_factory):
    steps, _, summaries = synthetic_run(image_shape=(40, 80))
    root = tmp_path_factory.mktemp('bags')
    full = write_run_bag(root / 'full', steps, summaries, clock_topic=False)
    every3 = write_run_bag(root / 'every3', steps, summaries, clock_topic=False, image_every=3)
    return full, every3


@pytest.mark.unit
def test_gif_has_one_frame_per_recorded_image(bags, tmp_path):
    full, every3 = bags
    result = export_episode(full, 1, tmp_path / 'ep1.gif', scale=2)
    assert result.frames == 45  # states 0..44 of the evaluation episode
    assert result.fps == pytest.approx(20.0)  # 50 ms between stamps
    with Image.open(tmp_path / 'ep1.gif') as gif:
        assert gif.n_frames == 45
        assert gif.size == (160, 80)  # 80 x 40 frames, scale 2
        gif.seek(2)
        frame = np.asarray(gif.convert('RGB'))
        assert tuple(frame[-1, -1]) == (10, 10, 10)  # synthetic pixel value 5 * step
        assert tuple(frame[0, 0]) == (0, 0, 0)  # the overlay's box
    # training frames kept every 3rd step: episode 0 has states 0..58 -> 20 frames
    result = export_episode(every3, 0, tmp_path / 'ep0.gif', overlay=False)
    assert result.frames == 20 and result.fps == pytest.approx(20.0 / 3)
    with Image.open(tmp_path / 'ep0.gif') as gif:
        assert gif.n_frames == 20


@pytest.mark.unit
def test_mp4_via_cli(bags, tmp_path):
    import imageio.v2 as imageio

    full, _ = bags
    out = subprocess.run(
        [sys.executable, '-m', 'curla_trainer.cli', 'bag', 'export', str(full), '--episode',
         '1', '--out', str(tmp_path / 'ep1.mp4')], capture_output=True, text=True)
    assert out.returncode == 0, out.stderr
    assert '45 frames' in out.stderr
    reader = imageio.get_reader(tmp_path / 'ep1.mp4')
    try:
        assert reader.count_frames() == 45
        assert reader.get_meta_data()['size'] == (240, 120)
    finally:
        reader.close()


@pytest.mark.unit
def test_export_errors_say_what_is_valid(bags, tmp_path):
    full, _ = bags
    with pytest.raises(BagError, match='has episodes 0..3'):
        export_episode(full, 9, tmp_path / 'x.gif')
    with pytest.raises(BagError, match='must end in .gif or .mp4'):
        export_episode(full, 1, tmp_path / 'x.avi')


@pytest.mark.unit
def test_export_of_a_bag_of_two_workers_takes_the_episodes_worker_camera(tmp_path):
    from curla_trainer.bag.synthetic import worker_runs, write_workers_bag

    streams, live = worker_runs(2, image_shape=(40, 80))
    bag = write_workers_bag(tmp_path / 'w', streams)
    for record in live[:2]:          # the trainer's numbers: 0 is worker 1's, 1 worker 0's
        result = export_episode(bag, record.episode, tmp_path / f'{record.episode}.gif')
        assert result.topics == (f'/w{record.worker}/camera/image_raw',)
        assert result.frames == record.steps + 1
    # each worker's killed last episode keeps its sim's number, the same for both
    with pytest.raises(BagError, match='workers \\[0, 1\\].*--worker K'):
        export_episode(bag, 3, tmp_path / 'x.gif')
    result = export_episode(bag, 3, tmp_path / 'x.gif', worker=1)
    assert result.topics == ('/w1/camera/image_raw',) and result.frames == 25
    with pytest.raises(BagError, match='episode 0 of worker 0 is not in'):
        export_episode(bag, 0, tmp_path / 'x.gif', worker=0)
