import json
import math

import numpy as np
import pytest
import torch

from curla_agent.errors import ConfigError, CurlaAgentError
from curla_agent.vae import data, weights_io
from curla_agent.vae.collect import CollectConfig, Schedule, plan_episodes
from curla_agent.vae.config import Target, VAEConfig
from curla_agent.vae.encoder import EncoderInputError, load_encoder
from curla_agent.vae.evaluate import (
    PALETTE,
    evaluate,
    save_reconstruction_grid,
    save_traversals,
)
from curla_agent.vae.loss import (
    bce_per_sample,
    ce_per_sample,
    kl_to_standard_normal,
    negative_elbo,
)
from curla_agent.vae.model import VAE, decoder_output_paddings, encoder_shapes, to_input
from curla_agent.vae.train import train

torch.set_num_threads(1)
LN2 = math.log(2.0)
TINY = dict(image_height=16, image_width=32, filters=(4, 8), z_dim=4, batch_size=10,
            learning_rate=1e-2, num_threads=1, num_classes=3)


# --- config and shapes --------------------------------------------------------------
@pytest.mark.unit
def test_defaults_are_table_1():
    cfg = VAEConfig()
    assert (cfg.z_dim, cfg.learning_rate, cfg.beta, cfg.batch_size) == (64, 1e-4, 1.0, 100)
    assert cfg.target is Target.RGB and cfg.out_channels == 3
    assert (cfg.image_height, cfg.image_width, cfg.filters) == (80, 160, (32, 64, 128, 256))


@pytest.mark.unit
def test_bad_target_names_the_valid_ones():
    with pytest.raises(ConfigError, match="unknown value 'depth'; valid: 'rgb', 'segmentation'"):
        VAEConfig(target='depth')
    with pytest.raises(ConfigError, match='z_dim'):
        VAEConfig(z_dim=0)


@pytest.mark.unit
def test_shape_arithmetic_80x160():
    # floor((n - 4) / 2) + 1 per layer: 80 -> 39 -> 18 -> 8 -> 3 and 160 -> 79 -> 38 -> 18 -> 8.
    cfg = VAEConfig()
    assert encoder_shapes(cfg) == [(3, 80, 160), (32, 39, 79), (64, 18, 38), (128, 8, 18),
                                   (256, 3, 8)]
    # (n - 1) * 2 + 4 + pad must land back on the encoder's input of that layer.
    assert decoder_output_paddings(cfg) == [(0, 0), (0, 0), (1, 1), (0, 0)]


@pytest.mark.unit
@pytest.mark.parametrize('target, channels', [('rgb', 3), ('segmentation', 6)])
def test_every_layer_output_shape(target, channels):
    model = VAE(VAEConfig(target=target)).eval()
    seen = []
    for layer in [*model.encoder.convs, *model.decoder.deconvs]:
        if isinstance(layer, (torch.nn.Conv2d, torch.nn.ConvTranspose2d)):
            layer.register_forward_hook(lambda m, i, o: seen.append(tuple(o.shape[1:])))
    with torch.no_grad():
        out = model(torch.rand(2, 3, 80, 160))
    assert seen == [(32, 39, 79), (64, 18, 38), (128, 8, 18), (256, 3, 8),
                    (128, 8, 18), (64, 18, 38), (32, 39, 79), (channels, 80, 160)]
    assert out.mu.shape == out.logvar.shape == out.z.shape == (2, 64)
    assert out.logits.shape == (2, channels, 80, 160)


# --- the ELBO -----------------------------------------------------------------------
@pytest.mark.unit
def test_kl_hand_computed():
    mu = torch.tensor([[0.0, 0.0], [1.0, 0.0]])
    logvar = torch.tensor([[0.0, 0.0], [0.0, LN2]])
    # sample 2: dim 1 -0.5(1 + 0 - 1 - 1) = 0.5; dim 2 -0.5(1 + ln2 - 0 - 2) = 0.153426
    assert kl_to_standard_normal(mu, logvar).tolist() == pytest.approx([0.0, 0.653426], abs=1e-6)


@pytest.mark.unit
def test_bce_hand_computed():
    logits = torch.tensor([[math.log(3.0), 0.0], [math.log(3.0), 0.0]])   # sigmoid 0.75, 0.5
    target = torch.tensor([[1.0, 0.5], [0.0, 1.0]])
    # row 1: -ln 0.75 + ln 2 = 0.980829; row 2: -ln 0.25 + ln 2 = 2.079442
    assert bce_per_sample(logits, target).tolist() == pytest.approx([0.980829, 2.079442],
                                                                    abs=1e-5)


@pytest.mark.unit
def test_ce_hand_computed():
    logits = torch.tensor([[[[0.0, math.log(3.0)]], [[0.0, 0.0]]]])    # (1, K=2, 1, 2)
    labels = torch.tensor([[[1, 1]]])
    # pixel 1: p = 1/2 -> ln 2; pixel 2: p(1) = 1/(3 + 1) -> ln 4
    assert ce_per_sample(logits, labels).tolist() == pytest.approx([3 * LN2], abs=1e-6)


@pytest.mark.unit
def test_negative_elbo_means_over_batch():
    terms = negative_elbo(torch.tensor([1.0, 3.0]), torch.tensor([2.0, 4.0]), beta=0.5)
    assert [t.item() for t in terms] == [3.5, 2.0, 3.0]


# --- dataset ------------------------------------------------------------------------
def _tiny_dataset(root, n_train=40, n_val=10):
    train_split = data.synthetic(n_train, 16, 32, seed=1)
    val_split = data.synthetic(n_val, 16, 32, seed=2)
    data.write(root, {'train': train_split, 'val': val_split},
               {'num_classes': 3, 'track': 'toy'})
    return train_split, val_split


@pytest.mark.unit
def test_dataset_round_trip(tmp_path):
    (tr_img, tr_seg), (va_img, va_seg) = _tiny_dataset(tmp_path / 'ds', 7, 3)
    meta = data.read_meta(tmp_path / 'ds')
    assert meta['splits'] == {'train': 7, 'val': 3} and meta['complete'] is True
    fields = (meta['height'], meta['width'], meta['num_classes'], meta['track'])
    assert fields == (16, 32, 3, 'toy')
    train_split = data.load_split(tmp_path / 'ds', 'train')
    val_split = data.load_split(tmp_path / 'ds', 'val', mmap=False)
    assert isinstance(train_split.images, np.memmap)
    np.testing.assert_array_equal(train_split.images, tr_img)
    np.testing.assert_array_equal(train_split.seg, tr_seg)
    np.testing.assert_array_equal(val_split.images, va_img)
    np.testing.assert_array_equal(val_split.seg, va_seg)


@pytest.mark.unit
def test_incomplete_or_foreign_dataset_is_refused(tmp_path):
    data.create(tmp_path / 'a', {'train': 2, 'val': 1}, 16, 32, {})
    with pytest.raises(data.DatasetError, match='incomplete'):
        data.load_split(tmp_path / 'a', 'train')
    (tmp_path / 'b').mkdir()
    (tmp_path / 'b' / 'meta.json').write_text(json.dumps({'format': 'other'}))
    with pytest.raises(data.DatasetError, match='curla-vae-dataset'):
        data.read_meta(tmp_path / 'b')


@pytest.mark.unit
def test_collection_plan_split_is_exact_and_seeded():
    cfg = CollectConfig()
    plan = plan_episodes(cfg)
    for split, total in (('train', 9000), ('val', 1000)):
        covered = sorted(i for p in plan if p.split == split
                         for i in range(p.offset, p.offset + p.frames))
        assert covered == list(range(total))
    assert plan == plan_episodes(CollectConfig())
    assert plan != plan_episodes(CollectConfig(seed=1))
    odd = plan_episodes(CollectConfig(images=250, val_images=30, frames_per_episode=100))
    assert sorted((p.split, p.frames) for p in odd) == [
        ('train', 20), ('train', 100), ('train', 100), ('val', 30)]


@pytest.mark.unit
def test_schedule_covers_standstill_speed_and_edges():
    cfg = CollectConfig()
    schedule = Schedule(cfg, np.random.default_rng(3))
    targets = [schedule.next() for _ in range(20_000)]
    kmh = np.array([t.kmh for t in targets])
    offset = np.array([t.offset_m for t in targets])
    assert (kmh == 0).any() and kmh.max() > 90 and kmh.max() <= cfg.max_kmh
    assert (np.abs(offset) > 1.75).mean() > 0.05 and np.abs(offset).max() <= cfg.max_offset_m
    again = Schedule(cfg, np.random.default_rng(3))
    assert [again.next() for _ in range(100)] == targets[:100]


# --- training -----------------------------------------------------------------------
@pytest.mark.unit
def test_training_lowers_the_loss_and_resume_continues(tmp_path):
    _tiny_dataset(tmp_path / 'ds')
    cfg3 = VAEConfig(**TINY, max_epochs=3)
    cfg5 = VAEConfig(**TINY, max_epochs=5)
    first = train(cfg3, tmp_path / 'ds', tmp_path / 'resumed', progress=False)
    assert (first.epochs, first.global_step) == (3, 12)
    history = json.loads((tmp_path / 'resumed' / 'history.json').read_text())['history']
    assert history[-1]['val_loss'] < history[0]['val_loss']
    assert history[-1]['train_loss'] < history[0]['train_loss']
    resumed = train(cfg5, tmp_path / 'ds', tmp_path / 'resumed', progress=False)
    assert (resumed.epochs, resumed.global_step) == (5, 20)
    history = json.loads((tmp_path / 'resumed' / 'history.json').read_text())['history']
    assert [h['epoch'] for h in history] == [1, 2, 3, 4, 5]
    assert [h['step'] for h in history] == [4, 8, 12, 16, 20]
    assert all(h['seconds'] > 0 for h in history)
    straight = train(cfg5, tmp_path / 'ds', tmp_path / 'straight', progress=False)
    a = torch.load(tmp_path / 'resumed' / 'checkpoint.pt', weights_only=True)['model']
    b = torch.load(tmp_path / 'straight' / 'checkpoint.pt', weights_only=True)['model']
    assert all(torch.equal(a[k], b[k]) for k in a)    # interruption changes nothing
    assert straight.best_val_loss == resumed.best_val_loss
    assert not list((tmp_path / 'resumed').glob('*.tmp'))
    with pytest.raises(Exception, match='different config'):
        train(VAEConfig(**{**TINY, 'z_dim': 5}), tmp_path / 'ds', tmp_path / 'resumed',
              progress=False)


def _picture_cells(path, rows, cols, h=16, w=32, gap=2):
    """Decode a picture grid PNG: RGB, drawn at 2x (nearest), white gaps; its cells."""
    from PIL import Image

    with Image.open(path) as img:
        assert img.format == 'PNG' and img.mode == 'RGB'
        assert img.size == ((cols * (w + gap) - gap) * 2, (rows * (h + gap) - gap) * 2)
        big = np.asarray(img)
    small = big[::2, ::2]
    np.testing.assert_array_equal(big, small.repeat(2, axis=0).repeat(2, axis=1))
    cells, gaps = {}, np.ones(small.shape[:2], bool)
    for r in range(rows):
        for c in range(cols):
            box = np.s_[r * (h + gap):r * (h + gap) + h, c * (w + gap):c * (w + gap) + w]
            cells[r, c] = small[box]
            gaps[box] = False
    assert (small[gaps] == 255).all()
    return cells


@pytest.mark.unit
def test_export_ships_the_best_epoch_and_keeps_the_other_report_entries(tmp_path):
    from curla_agent.vae.commands import ship_run
    from curla_agent.vae.model import VAE

    _, (val_images, val_seg) = _tiny_dataset(tmp_path / 'ds')
    cfg = VAEConfig(**{**TINY, 'target': 'segmentation'}, max_epochs=2)
    result = train(cfg, tmp_path / 'ds', tmp_path / 'run', progress=False)
    docs = tmp_path / 'docs'
    docs.mkdir()
    (docs / 'vae_eval.json').write_text(json.dumps({'rgb': {'kl': 1.0}, 'timings': {}}))
    figures = ship_run(tmp_path / 'run', tmp_path / 'ds', tmp_path / 'w', docs)
    report = json.loads((docs / 'vae_eval.json').read_text())
    assert report['rgb'] == {'kl': 1.0} and 'timings' in report   # other entries kept
    entry = report['segmentation']
    assert entry == json.loads(json.dumps(figures))
    assert (entry['epochs'], entry['best_epoch']) == (2, result.best_epoch)
    assert len(entry['val_loss_by_epoch']) == 2 and 0.0 <= entry['pixel_accuracy'] <= 1.0
    # the shipped files are best.pt in float16, and the encoder loads from them
    best = VAE(cfg)
    best.load_state_dict(torch.load(tmp_path / 'run' / 'best.pt', weights_only=True))
    shipped = weights_io.load_vae('segmentation', tmp_path / 'w' / 'segmentation_encoder.pt',
                                  tmp_path / 'w' / 'segmentation_decoder.pt')
    # The pictures, decoded. Grid: 8 of the 10 val frames, idx = round(9 k / 7) = [0, 1, 3,
    # 4, 5, 6, 8, 9]; row 1 the frames, row 2 their true masks, row 3 argmax(decoder(mu)) of
    # the shipped weights, each in the palette colours of the class ids.
    idx = [0, 1, 3, 4, 5, 6, 8, 9]
    grid = _picture_cells(docs / 'images' / 'vae_segmentation_reconstructions.png', 3, 8)
    with torch.no_grad():
        logits = shipped(to_input(torch.from_numpy(val_images[idx])), sample=False).logits
    for c, (i, ids) in enumerate(zip(idx, logits.argmax(dim=1).numpy(), strict=True)):
        np.testing.assert_array_equal(grid[0, c], val_images[i])
        np.testing.assert_array_equal(grid[1, c], PALETTE[val_seg[i]])
        np.testing.assert_array_equal(grid[2, c], PALETTE[ids])
    # Traversals: one row per latent dim (z_dim 4 < 8 asked), 7 steps of -3..3 std. The
    # middle step is the base latent itself in every row: four copies of one picture.
    trav = _picture_cells(docs / 'images' / 'vae_segmentation_traversals.png', 4, 7)
    for r in range(4):
        np.testing.assert_array_equal(trav[r, 3], trav[0, 3])
    classes = {tuple(colour) for colour in PALETTE[:3]}
    assert all({tuple(p) for p in cell.reshape(-1, 3)} <= classes for cell in trav.values())
    for key, value in best.state_dict().items():
        torch.testing.assert_close(shipped.state_dict()[key], value.half().float(),
                                   rtol=0, atol=0)
    assert load_encoder(path=tmp_path / 'w' / 'segmentation_encoder.pt').z_dim == 4
    with pytest.raises(weights_io.WeightsError, match='no best.pt'):
        ship_run(tmp_path / 'ds', tmp_path / 'ds', tmp_path / 'w', docs)


@pytest.mark.unit
def test_early_stopping_stops_after_patience(tmp_path):
    _tiny_dataset(tmp_path / 'ds')
    # lr 0 never improves after epoch 1, so patience 2 stops at epoch 3.
    cfg = VAEConfig(**{**TINY, 'learning_rate': 1e-12}, max_epochs=10, patience=2,
                    min_delta=1.0)
    result = train(cfg, tmp_path / 'ds', tmp_path / 'out', progress=False)
    assert (result.epochs, result.best_epoch, result.stopped_early) == (3, 1, True)


# --- weights ------------------------------------------------------------------------
@pytest.mark.unit
@pytest.mark.parametrize('target', ['rgb', 'segmentation'])
def test_weights_round_trip_every_tensor(tmp_path, target):
    torch.manual_seed(0)
    model = VAE(VAEConfig(target=target, filters=(4, 4, 4, 4), z_dim=8))
    paths = weights_io.export(model, tmp_path, {'kl': 1.5})
    payload = torch.load(paths['encoder'], weights_only=True)
    assert payload['metrics'] == {'kl': 1.5} and payload['part'] == 'encoder'
    loaded = weights_io.load_vae(target, paths['encoder'], paths['decoder'])
    assert loaded.cfg == model.cfg
    original, back = model.state_dict(), loaded.state_dict()
    assert original.keys() == back.keys()
    for key in original:
        assert back[key].dtype == torch.float32
        torch.testing.assert_close(back[key], original[key].half().float(), rtol=0, atol=0)
    encoder = load_encoder(path=paths['encoder'])
    image = np.random.default_rng(0).integers(0, 256, (80, 160, 3), dtype=np.uint8)
    with torch.no_grad():
        x = torch.from_numpy(image).permute(2, 0, 1)[None].float() / 255
        expected = loaded.encoder(x)[0][0].numpy()
    z = encoder(image)
    assert z.dtype == np.float32 and z.shape == (8,)
    np.testing.assert_allclose(z, expected, rtol=0, atol=1e-6)
    with pytest.raises(EncoderInputError, match=r'expected uint8 \(80, 160, 3\)'):
        encoder(image[:40])
    with pytest.raises(weights_io.WeightsError, match='not found'):
        weights_io.read(tmp_path / 'missing.pt')


def test_onnxruntime_backend_matches_the_torch_module(tmp_path):
    # Table 1 sizes, random weights: the ONNX graph (cast, scale, transpose, 4 conv, mean
    # head) must compute what ConvEncoder computes, frame by frame.
    from curla_agent.vae.encoder import Backend

    torch.manual_seed(3)
    paths = weights_io.export(VAE(VAEConfig()), tmp_path)
    fast = load_encoder(path=paths['encoder'], backend='onnxruntime')
    ref = load_encoder(path=paths['encoder'], backend=Backend.TORCH)
    assert (fast.backend, ref.backend) == (Backend.ONNXRUNTIME, Backend.TORCH)
    frames = np.random.default_rng(1).integers(0, 256, (4, 80, 160, 3), dtype=np.uint8)
    for frame in frames:
        a, b = fast(frame), ref(frame)
        assert a.dtype == np.float32 and a.shape == (64,)
        np.testing.assert_allclose(a, b, rtol=0, atol=1e-5 * max(1.0, float(np.abs(b).max())))
    assert not np.allclose(fast(frames[0]), fast(frames[1]))  # it does look at the frame
    with pytest.raises(EncoderInputError):
        fast(frames[0].astype(np.float32))
    with pytest.raises(CurlaAgentError, match="valid: 'onnxruntime', 'torch'"):
        load_encoder(path=paths['encoder'], backend='tensorrt')


# --- evaluation ---------------------------------------------------------------------
def _zeroed(cfg):
    model = VAE(cfg)
    with torch.no_grad():
        for p in model.parameters():
            p.zero_()
    return model.eval()


@pytest.mark.unit
def test_evaluate_hand_computed_rgb(tmp_path):
    # All weights zero: mu = logvar = 0 (KL 0), logits 0 -> sigmoid 0.5; white frames.
    cfg = VAEConfig(**TINY)
    split = data.Split(np.full((4, 16, 32, 3), 255, np.uint8), np.zeros((4, 16, 32), np.uint8))
    figures = evaluate(_zeroed(cfg), split, cfg)
    assert figures['recon_per_pixel'] == pytest.approx(3 * LN2, rel=1e-6)   # 3 channels
    assert figures['kl'] == pytest.approx(0.0, abs=1e-9)
    assert figures['mse'] == pytest.approx(0.25, rel=1e-6)
    assert figures['bce_floor_per_pixel'] == pytest.approx(0.0, abs=1e-9)
    grey = data.Split(np.full((2, 16, 32, 3), 51, np.uint8), split.seg[:2])   # 0.2
    # binary entropy of 0.2 per value: -(0.2 ln 0.2 + 0.8 ln 0.8) = 0.500402, x 3 channels
    assert evaluate(_zeroed(cfg), grey, cfg)['bce_floor_per_pixel'] == pytest.approx(
        1.501206, rel=1e-5)
    grid = save_reconstruction_grid(_zeroed(cfg), split, cfg, tmp_path / 'g.png', n=4)
    trav = save_traversals(_zeroed(cfg), split, cfg, tmp_path / 't.png', dims=2, steps=3)
    from PIL import Image
    assert Image.open(grid).size == ((4 * 34 - 2) * 2, (2 * 18 - 2) * 2)
    assert Image.open(trav).size == ((3 * 34 - 2) * 2, (2 * 18 - 2) * 2)


@pytest.mark.unit
def test_evaluate_hand_computed_segmentation():
    cfg = VAEConfig(**TINY, target='segmentation')      # K = 3, uniform softmax
    seg = np.zeros((2, 16, 32), np.uint8)
    seg[:, :4] = 2                                      # a quarter of the pixels are class 2
    split = data.Split(np.zeros((2, 16, 32, 3), np.uint8), seg)
    figures = evaluate(_zeroed(cfg), split, cfg)
    assert figures['recon_per_pixel'] == pytest.approx(math.log(3), rel=1e-6)
    assert figures['mse'] == pytest.approx(2 / 9, rel=1e-6)   # ((2/3)^2 + 2 (1/3)^2) / 3
    assert figures['pixel_accuracy'] == pytest.approx(0.75)   # ties -> class 0


# --- collection in the real simulator -----------------------------------------------
@pytest.mark.unit
def test_collect_is_reproducible_and_resumes(tmp_path):
    from curla_agent.vae.collect import collect
    from curla_sim.world import SegClass

    cfg = CollectConfig(images=24, val_images=8, frames_per_episode=8, every=2, max_traffic=2,
                        seed=5)
    meta = collect(cfg, tmp_path / 'a', progress=False)
    assert meta['complete'] and meta['splits'] == {'train': 16, 'val': 8}
    assert meta['num_classes'] == len(SegClass) and sorted(meta['episodes_done']) == [0, 1, 2]
    a = {s: data.load_split(tmp_path / 'a', s) for s in data.SPLITS}
    assert a['train'].images.std() > 10 and a['train'].seg.max() < len(SegClass)
    assert {SegClass.ROAD, SegClass.GRASS} <= set(np.unique(a['val'].seg).tolist())
    # Interrupted after two episodes: the rerun redoes only the third and matches run a.
    collect(cfg, tmp_path / 'b', progress=False)
    lost = plan_episodes(cfg)[1]
    split = data.open_for_append(tmp_path / 'b')[lost.split]
    split.images[lost.offset:lost.offset + lost.frames] = 0
    split.images.flush()
    data.update_meta(tmp_path / 'b', complete=False, episodes_done=[0, 2])
    collect(cfg, tmp_path / 'b', progress=False)
    for s in data.SPLITS:
        b = data.load_split(tmp_path / 'b', s)
        np.testing.assert_array_equal(a[s].images, b.images)
        np.testing.assert_array_equal(a[s].seg, b.seg)
    with pytest.raises(ConfigError, match='other settings'):
        collect(CollectConfig(images=24, val_images=8, frames_per_episode=8, seed=6),
                tmp_path / 'b', progress=False)
