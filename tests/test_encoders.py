"""Frozen encoders: image layout checks, DINOv2 (tiny random config), autoencoder training, identity."""

from __future__ import annotations

import argparse
import json
from dataclasses import replace

import numpy as np
import pytest
import torch

from dynaguide.encoders import (
    AutoencoderConfig,
    AutoencoderEncoder,
    DinoEncoder,
    IdentityEncoder,
    build_encoder,
    load_encoder,
    resize_images,
    to_model_images,
    to_uint8_images,
    train_autoencoder,
)
from dynaguide.encoders.autoencoder import AUTOENCODER_TRAINING, TRAINING_STATE, training_dir

transformers = pytest.importorskip("transformers")
from transformers import Dinov2Config, Dinov2WithRegistersConfig  # noqa: E402


def squares(n: int, size: int = 32, seed: int = 0) -> np.ndarray:
    """Synthetic frames: 1-3 coloured squares on white, uint8 (n, size, size, 3)."""
    rng = np.random.default_rng(seed)
    images = np.full((n, size, size, 3), 255, np.uint8)
    for i in range(n):
        for _ in range(rng.integers(1, 4)):
            side = int(rng.integers(size // 6, size // 3))
            x, y = rng.integers(0, size - side, 2)
            images[i, y : y + side, x : x + side] = rng.integers(0, 256, 3)
    return images


def tiny_dino_config(**kw) -> Dinov2Config:
    return Dinov2Config(
        hidden_size=32,
        num_hidden_layers=2,
        num_attention_heads=2,
        intermediate_size=64,
        patch_size=14,
        image_size=224,
        **kw,
    )


@pytest.fixture(autouse=True)
def one_thread():
    # Tiny convolutions gain nothing from a second thread, and on a shared 2-core machine OpenMP
    # spin-waiting makes 2 threads ~5x slower than 1.
    previous = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(previous)


TINY_AE = AutoencoderConfig(image_size=32, downsample=4, base_channels=8, max_channels=32, latent_channels=8)


# ----------------------------------------------------------------------------------------- images
def test_to_model_images_accepts_uint8_hwc_numpy_and_torch():
    x = np.random.default_rng(0).integers(0, 256, (2, 5, 7, 3), dtype=np.uint8)
    out = to_model_images(x)
    assert out.dtype == torch.float32 and out.shape == (2, 3, 5, 7)
    np.testing.assert_allclose(out.permute(0, 2, 3, 1).numpy(), x / 255.0, atol=1e-7)
    assert torch.equal(to_model_images(torch.from_numpy(x)), out)


def test_to_model_images_accepts_float_chw_and_keeps_grad():
    x = torch.rand(2, 3, 4, 4, requires_grad=True)
    out = to_model_images(x)
    out.sum().backward()
    assert torch.equal(x.grad, torch.ones_like(x))
    half = to_model_images(np.full((1, 3, 2, 2), 0.5, np.float64))
    assert half.dtype == torch.float32 and torch.all(half == 0.5)


@pytest.mark.parametrize(
    "bad, words",
    [
        (np.zeros((2, 3, 8, 8), np.uint8), ["channel-last", "permute"]),  # uint8 CHW
        (np.zeros((2, 8, 8, 3), np.float32), ["channel-first", "permute"]),  # float HWC
        (np.full((1, 3, 4, 4), 200.0, np.float32), ["[0, 1]", "divide by 255"]),  # 0..255 floats
        (np.full((1, 3, 4, 4), -0.5, np.float32), ["[0, 1]"]),
        (np.zeros((8, 8, 3), np.uint8), ["4-D", "x[None]"]),  # a single frame
        (np.zeros((1, 2, 8, 8, 3), np.uint8), ["4-D"]),
        (np.full((1, 3, 2, 2), np.nan, np.float32), ["NaN"]),
        (np.zeros((1, 8, 8, 4), np.uint8), ["3 channels"]),  # RGBA
        (np.zeros((1, 8, 8, 3), np.int64), ["uint8", "astype"]),
    ],
)
def test_to_model_images_rejects_with_a_message_naming_the_fix(bad, words):
    with pytest.raises(ValueError) as err:
        to_model_images(bad)
    for w in words:
        assert w in str(err.value)
    with pytest.raises(ValueError):  # same for torch tensors
        to_model_images(torch.from_numpy(bad))


def test_to_model_images_rejects_non_arrays():
    with pytest.raises(TypeError, match="np.stack"):
        to_model_images([[1, 2, 3]])


def test_resize_images_bilinear_shape_constant_and_grad():
    x = torch.full((2, 3, 40, 40), 0.3, requires_grad=True)
    y = resize_images(x, 14)
    assert y.shape == (2, 3, 14, 14)
    torch.testing.assert_close(y, torch.full_like(y, 0.3))
    y.sum().backward()
    assert x.grad is not None and x.grad.abs().sum() > 0
    assert resize_images(x, (40, 40)) is x
    assert resize_images(torch.rand(1, 3, 8, 8), (4, 6)).shape == (1, 3, 4, 6)
    with pytest.raises(ValueError, match="to_model_images"):
        resize_images(torch.rand(3, 8, 8), 4)


def test_to_uint8_images_inverts_to_model_images():
    x = squares(3)
    assert np.array_equal(to_uint8_images(to_model_images(x)), x)


# ------------------------------------------------------------------------------------------- dino
@pytest.fixture(scope="module")
def dino() -> DinoEncoder:
    return DinoEncoder.from_config(tiny_dino_config(), image_size=224, seed=0)


def test_dino_tokens_shape_and_pooling(dino):
    images = squares(2, size=64)
    tokens = dino(images)
    assert dino.latent_shape == (256, 32) and tokens.shape == (2, 256, 32)  # (224/14)^2 patches

    pooled_enc = DinoEncoder.from_config(tiny_dino_config(), image_size=224, pool=2, seed=0)
    pooled = pooled_enc(images)
    assert pooled_enc.latent_shape == (64, 32) and pooled.shape == (2, 64, 32)  # 16x16 -> 8x8
    # pooled token (0, 0) is the mean of the 2x2 top-left patches of the unpooled grid (row-major)
    grid = tokens.reshape(2, 16, 16, 32)
    torch.testing.assert_close(pooled[:, 0], grid[:, :2, :2].mean(dim=(1, 2)))

    small = DinoEncoder.from_config(tiny_dino_config(), image_size=112, seed=0)
    assert small(images).shape == (2, 64, 32) and small.latent_shape == (64, 32)


def test_dino_returns_layernormed_patch_tokens_not_cls(dino):
    images = to_model_images(squares(2, size=224))
    tokens = dino(images)
    x = (images - dino.mean) / dino.std
    out = dino.backbone(pixel_values=x, output_hidden_states=True)
    pre_norm = out.hidden_states[-1]  # (B, 1+256, D) before the final layernorm
    torch.testing.assert_close(tokens, dino.backbone.layernorm(pre_norm)[:, 1:])
    torch.testing.assert_close(tokens, out.last_hidden_state[:, 1:])
    assert not torch.allclose(tokens, pre_norm[:, 1:])


def test_dino_uint8_and_float_inputs_agree(dino):
    images = squares(2, size=224)
    torch.testing.assert_close(dino(images), dino(to_model_images(images)))


def test_dino_is_frozen_but_input_gradients_flow(dino):
    assert all(not p.requires_grad for p in dino.parameters())
    dino.train()
    assert not dino.training and not dino.backbone.training
    x = to_model_images(squares(1, size=224)).requires_grad_(True)
    dino(x).pow(2).sum().backward()
    assert x.grad is not None and x.grad.abs().sum() > 0
    assert all(p.grad is None for p in dino.parameters())


def test_dino_rejects_bad_sizes():
    with pytest.raises(ValueError, match="multiple of the patch size"):
        DinoEncoder.from_config(tiny_dino_config(), image_size=100)
    with pytest.raises(ValueError, match="pool"):
        DinoEncoder.from_config(tiny_dino_config(), image_size=224, pool=3)


def test_dino_save_pretrained_then_from_local_path_is_identical(dino, tmp_path):
    pooled = DinoEncoder.from_config(tiny_dino_config(), image_size=112, pool=2, seed=1)
    pooled.save_pretrained(tmp_path / "hf")
    reloaded = DinoEncoder.from_pretrained(tmp_path / "hf")
    assert reloaded.config.image_size == 112 and reloaded.config.pool == 2
    images = squares(3, size=64)
    torch.testing.assert_close(reloaded(images), pooled(images), rtol=0, atol=0)
    # load_encoder recognises a HF DINOv2 directory too
    torch.testing.assert_close(load_encoder(tmp_path / "hf")(images), pooled(images), rtol=0, atol=0)
    # and our own artifact format (typed config + safetensors)
    dino.save(tmp_path / "artifact")
    torch.testing.assert_close(load_encoder(tmp_path / "artifact")(images), dino(images), rtol=0, atol=0)


def test_dino_from_pretrained_missing_dir_says_how_to_get_weights(tmp_path):
    with pytest.raises(FileNotFoundError, match="huggingface-cli download"):
        DinoEncoder.from_pretrained(tmp_path / "nothing-here")


def test_dino_with_registers_skips_register_tokens():
    cfg = Dinov2WithRegistersConfig(
        hidden_size=32,
        num_hidden_layers=1,
        num_attention_heads=2,
        intermediate_size=64,
        patch_size=14,
        num_register_tokens=4,
    )
    enc = DinoEncoder.from_config(cfg, image_size=56)
    assert enc.num_prefix_tokens == 5
    images = to_model_images(squares(1, size=56))
    tokens = enc(images)
    assert tokens.shape == (1, 16, 32)
    full = enc.backbone(pixel_values=(images - enc.mean) / enc.std).last_hidden_state
    torch.testing.assert_close(tokens, full[:, 5:])


def test_build_encoder_by_name():
    enc = build_encoder("dino", config=tiny_dino_config().to_dict(), image_size=56)
    assert isinstance(enc, DinoEncoder) and enc.latent_shape == (16, 32)
    ae = build_encoder("autoencoder", image_size=32, downsample=4, base_channels=8, latent_channels=4)
    assert isinstance(ae, AutoencoderEncoder) and ae.latent_shape == (64, 4)
    assert build_encoder("identity", dim=3).latent_shape == (1, 3)
    with pytest.raises(ValueError, match="Unknown encoder"):
        build_encoder("resnet")
    with pytest.raises(ValueError, match="pretrained="):
        build_encoder("dino")


def test_encode_numpy_matches_forward_in_uneven_chunks(dino):
    images = squares(5, size=28)
    feats = dino.encode_numpy(images, batch_size=2, progress=False)
    assert feats.dtype == np.float32 and feats.shape == (5, 256, 32)
    np.testing.assert_allclose(feats, dino(images).numpy(), atol=1e-5)
    with pytest.raises(ValueError, match="batch_size"):
        dino.encode_numpy(images, batch_size=0)


def test_encoding_a_dataset_or_a_history_builds_no_autograd_graph():
    ae = build_encoder("autoencoder", image_size=32, downsample=4, base_channels=8, latent_channels=4)
    grad_modes = []
    ae.register_forward_pre_hook(lambda module, args: grad_modes.append(torch.is_grad_enabled()))
    frames = np.zeros((3, 32, 32, 3), np.uint8)
    ae.encode_numpy(frames, batch_size=2, progress=False)
    history = ae.history_features(frames.reshape(1, 3, 32, 32, 3))
    assert history.shape == (1, 3, 64 * 4) and history.dtype == np.float32
    assert grad_modes == [False, False, False]


# ------------------------------------------------------------------------------------ autoencoder
def test_autoencoder_config_validation():
    with pytest.raises(ValueError, match="power of 2"):
        AutoencoderConfig(downsample=6)
    with pytest.raises(ValueError, match="multiple of downsample"):
        AutoencoderConfig(image_size=60, downsample=8)
    cfg = AutoencoderConfig()  # the documented default: 64 px -> 8x8 grid x 8 channels
    assert build_encoder("autoencoder", config=cfg).latent_shape == (64, 8)


def test_autoencoder_trains_and_reconstruction_improves(tmp_path):
    train, held_out = squares(256, seed=0), squares(32, seed=1)
    untrained = AutoencoderEncoder.from_config(TINY_AE, seed=0)
    x = to_model_images(held_out)
    mse_before = float(((untrained.reconstruct(held_out) - x) ** 2).mean())

    training = replace(AUTOENCODER_TRAINING, steps=120, batch_size=16, seed=0, checkpoint_every=50)
    result = train_autoencoder(TINY_AE, train, training, tmp_path / "ae", progress=False)
    assert result.start_step == 0 and result.step == 120 and len(result.losses) == 120
    first, last = np.mean(result.losses[:10]), np.mean(result.losses[-10:])
    assert last < first / 3, (first, last)
    mse_after = float(((result.encoder.reconstruct(held_out) - x) ** 2).mean())
    assert mse_after < mse_before / 10, (mse_before, mse_after)
    # it learned the squares, not just the background: 3x better than painting the mean colour
    mean_colour = to_model_images(train).mean(dim=(0, 2, 3), keepdim=True)
    mse_mean_colour = float(((mean_colour - x) ** 2).mean())
    assert mse_after < mse_mean_colour / 3, (mse_mean_colour, mse_after)

    # the artifact round-trips through load_encoder: same tokens, same decoded pictures
    loaded = load_encoder(tmp_path / "ae")
    assert isinstance(loaded, AutoencoderEncoder) and loaded.config == TINY_AE
    tokens = loaded(held_out)
    assert tokens.shape == (32, 64, 8)
    torch.testing.assert_close(tokens, result.encoder(held_out), rtol=0, atol=0)
    pictures = loaded.decode_uint8(tokens)
    assert pictures.shape == (32, 32, 32, 3) and pictures.dtype == np.uint8
    torch.testing.assert_close(loaded.decode(tokens.flatten(1)), loaded.decode(tokens))  # flattened tokens too
    meta = json.loads((tmp_path / "ae" / "config.json").read_text())
    assert meta["kind"] == "encoder/autoencoder" and meta["extra"]["step"] == 120
    assert all(not p.requires_grad for p in loaded.parameters())


def test_autoencoder_resume_continues_from_the_saved_step(tmp_path):
    images = squares(64, seed=2)
    training = lambda steps: replace(AUTOENCODER_TRAINING, steps=steps, batch_size=8, seed=3, checkpoint_every=10)
    straight = train_autoencoder(TINY_AE, images, training(30), tmp_path / "straight", progress=False)

    first = train_autoencoder(TINY_AE, images, training(20), tmp_path / "run", progress=False)
    assert first.step == 20 and (training_dir(tmp_path / "run") / TRAINING_STATE).is_file()
    assert not (tmp_path / "run" / TRAINING_STATE).exists()  # the state is kept out of the artifact
    resumed = train_autoencoder(TINY_AE, images, training(30), tmp_path / "run", resume=True, progress=False)
    assert resumed.start_step == 20 and resumed.step == 30 and len(resumed.losses) == 30
    # weights, optimiser moments and batch order are restored: identical to the uninterrupted run
    np.testing.assert_allclose(resumed.losses, straight.losses, rtol=1e-5, atol=1e-7)
    for (name, a), b in zip(resumed.encoder.state_dict().items(), straight.encoder.state_dict().values()):
        torch.testing.assert_close(a, b, rtol=1e-4, atol=1e-6, msg=name)

    again = train_autoencoder(TINY_AE, images, training(30), tmp_path / "run", resume=True, progress=False)
    assert again.start_step == 30 and again.step == 30  # finished run: nothing to do
    fresh = train_autoencoder(TINY_AE, images, training(5), tmp_path / "run", resume=False, progress=False)
    assert fresh.start_step == 0 and fresh.step == 5

    other = AutoencoderConfig(image_size=32, downsample=4, base_channels=8, max_channels=32, latent_channels=4)
    with pytest.raises(ValueError, match="different AutoencoderConfig"):
        train_autoencoder(other, images, training(10), tmp_path / "run", resume=True, progress=False)


def test_autoencoder_resizes_input_and_validates_training_data(tmp_path):
    enc = AutoencoderEncoder.from_config(TINY_AE)
    assert enc(squares(2, size=48)).shape == (2, 64, 8)  # 48 px frames resized to 32
    result = train_autoencoder(
        TINY_AE, squares(8, size=48), replace(AUTOENCODER_TRAINING, steps=2, batch_size=4), progress=False
    )
    assert result.path is None and result.step == 2
    with pytest.raises(ValueError, match="uint8 numpy array"):
        train_autoencoder(TINY_AE, squares(8).astype(np.float32), replace(AUTOENCODER_TRAINING, steps=1))
    with pytest.raises(ValueError, match="channel-last"):
        train_autoencoder(TINY_AE, np.zeros((4, 3, 32, 32), np.uint8), replace(AUTOENCODER_TRAINING, steps=1))
    with pytest.raises(ValueError, match=r"\(B, 64, 8\)"):
        enc.decode(torch.zeros(2, 10, 8))


# --------------------------------------------------------------------------------------- identity
def test_identity_encoder_shapes_errors_and_round_trip(tmp_path):
    enc = IdentityEncoder(dim=3)
    state = np.arange(6, dtype=np.float64).reshape(2, 3)
    tokens = enc(state)
    assert tokens.shape == (2, 1, 3) and tokens.dtype == torch.float32
    assert np.array_equal(tokens[:, 0].numpy(), state.astype(np.float32))
    assert enc.encode_numpy(np.zeros((5, 3), np.float32), batch_size=2, progress=False).shape == (5, 1, 3)
    x = torch.zeros(4, 3, requires_grad=True)
    enc(x).sum().backward()
    assert torch.equal(x.grad, torch.ones(4, 3))
    with pytest.raises(ValueError, match=r"\(B, 3\)"):
        enc(np.zeros((2, 4)))
    with pytest.raises(ValueError, match=r"x\[None\]"):
        enc(np.zeros(3))
    with pytest.raises(ValueError, match="NaN"):
        enc(np.full((1, 3), np.inf))
    with pytest.raises(ValueError, match="positive int"):
        IdentityEncoder(dim=0)
    enc.save(tmp_path / "id")
    loaded = load_encoder(tmp_path / "id")
    assert isinstance(loaded, IdentityEncoder) and loaded.latent_shape == (1, 3)


def test_load_encoder_errors(tmp_path):
    with pytest.raises(FileNotFoundError, match="config.json"):
        load_encoder(tmp_path)
    (tmp_path / "config.json").write_text(json.dumps({"kind": "dynamics"}))
    with pytest.raises(ValueError, match="not an encoder"):
        load_encoder(tmp_path)


# ---------------------------------------------------------------------------------------- command
def test_train_encoder_command_on_an_episode_file(tmp_path):
    store = pytest.importorskip("dynaguide.data.store")
    from dynaguide.encoders.commands import add_commands

    path = tmp_path / "demos.hdf5"
    with store.EpisodeWriter(path, "toy", {}) as w:
        for e in range(3):
            frames = squares(6, seed=e)
            w.add_episode(
                np.zeros((6, 2), np.float32),
                {"image": frames, "pos": np.zeros((6, 2), np.float32)},
                None,
                "none",
                "none",
            )
    parser = argparse.ArgumentParser()
    add_commands(parser.add_subparsers())
    out = tmp_path / "enc"
    argv = [
        "train-encoder",
        "--data",
        str(path),
        "--out",
        str(out),
        "--steps",
        "4",
        "--batch-size",
        "4",
        "--downsample",
        "4",
        "--base-channels",
        "8",
        "--checkpoint-every",
        "2",
        "--every",
        "2",
        "--threads",
        "1",
    ]
    args = parser.parse_args(argv)
    assert args.func(args) == 0
    enc = load_encoder(out)
    assert enc.config.image_size == 32 and enc.latent_shape == (64, 8)
    assert json.loads((out / "config.json").read_text())["data_fingerprint"]
    with pytest.raises(FileExistsError, match="--resume"):  # never silently overwrite a trained encoder
        args.func(args)
    args = parser.parse_args(argv + ["--steps", "6", "--resume"])
    assert args.func(args) == 0
    assert json.loads((out / "config.json").read_text())["extra"]["step"] == 6
    bad = parser.parse_args(["train-encoder", "--data", str(path), "--obs-key", "pos", "--out", str(tmp_path / "x")])
    with pytest.raises(ValueError, match="RGB images"):
        bad.func(bad)
