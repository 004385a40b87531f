"""OpenCV preprocessing agrees with open_clip's own PIL transform."""

from __future__ import annotations

import cv2
import numpy as np
import open_clip
import pytest
import torch
from open_clip.transform import PreprocessCfg, image_transform_v2
from PIL import Image

from clip_state_recognition.core.embedding import ClipEmbedder
from clip_state_recognition.errors import ClipStateError, ImageDecodeError
from clip_state_recognition.core.model_spec import ModelSpec
from clip_state_recognition.core.preprocess import (PreprocessConfig, limit_image_threads,
                                                   preprocess_batch)

torch.set_num_threads(1)

PHOTO_SIZES = [(480, 640), (1080, 1920), (500, 300), (50, 80)]


def photo_like(height: int, width: int, seed: int) -> np.ndarray:
    """A synthetic 'photo': smooth colour gradients, filled shapes and sensor noise."""
    rng = np.random.default_rng(seed)
    rows, cols = np.mgrid[0:height, 0:width].astype(np.float32)
    image = np.zeros((height, width, 3), np.float32)
    for channel in range(3):
        slope_x, slope_y, phase = rng.uniform(-1, 1, 3)
        image[..., channel] = 128 + 80 * np.sin(6 * (slope_x * cols / width
                                                     + slope_y * rows / height + phase))
    for _ in range(8):
        colour = tuple(float(value) for value in rng.integers(0, 255, 3))
        corner = (int(rng.integers(0, width)), int(rng.integers(0, height)))
        if rng.random() < 0.5:
            radius = int(rng.integers(3, max(4, min(height, width) // 3)))
            cv2.circle(image, corner, radius, colour, -1, cv2.LINE_AA)
        else:
            other = (int(rng.integers(0, width)), int(rng.integers(0, height)))
            cv2.rectangle(image, corner, other, colour, -1)
    image += rng.normal(0, 8, image.shape)
    return np.clip(image, 0, 255).astype(np.uint8)


@pytest.fixture(scope="module")
def tiny() -> ClipEmbedder:
    return ClipEmbedder(ModelSpec.tiny_random(), device="cpu")


def open_clip_transform(config: PreprocessConfig):
    return image_transform_v2(PreprocessCfg(size=config.size, mean=config.mean, std=config.std,
                                            interpolation=config.interpolation,
                                            resize_mode=config.resize_mode,
                                            fill_color=config.fill_color), is_train=False)


@pytest.mark.parametrize("height,width", PHOTO_SIZES)
def test_embeddings_match_open_clip_transform(tiny: ClipEmbedder, height: int, width: int):
    reference = image_transform_v2(
        PreprocessCfg(**open_clip.get_model_preprocess_cfg(tiny.model)), is_train=False)
    for seed in range(3):
        image = photo_like(height, width, seed)
        ours = torch.from_numpy(preprocess_batch([image], tiny.preprocess_config))
        theirs = reference(Image.fromarray(image))[None]
        assert ours.shape == theirs.shape
        with torch.inference_mode():
            cosine = torch.nn.functional.cosine_similarity(
                tiny.model.encode_image(ours), tiny.model.encode_image(theirs))
        assert float(cosine[0]) >= 0.995, (height, width, seed, float(cosine[0]))


@pytest.mark.parametrize("mode", ["shortest", "longest", "squash"])
@pytest.mark.parametrize("height,width", [(480, 640), (300, 500), (20, 30)])
def test_pixels_match_open_clip_in_every_resize_mode(mode: str, height: int, width: int):
    config = PreprocessConfig(size=(32, 48), resize_mode=mode, fill_color=0)
    image = photo_like(height, width, 7)
    ours = preprocess_batch([image], config)[0]
    theirs = open_clip_transform(config)(Image.fromarray(image)).numpy()
    assert ours.shape == theirs.shape == (3, 32, 48)
    one_grey_level = 1 / (255 * max(config.std))
    assert float(np.abs(ours - theirs).mean()) < 4 * one_grey_level


def test_model_mean_grey_normalises_to_zero():
    config = PreprocessConfig(size=(8, 8))
    mean_grey = np.empty((20, 30, 3), np.uint8)
    mean_grey[:] = np.round(np.asarray(config.mean) * 255).astype(np.uint8)
    batch = preprocess_batch([mean_grey, mean_grey], config)
    assert batch.shape == (2, 3, 8, 8) and batch.dtype == np.float32
    assert batch.flags.c_contiguous
    assert float(np.abs(batch).max()) < 0.01


def test_longest_mode_pads_with_fill_colour():
    config = PreprocessConfig(size=(16, 16), resize_mode="longest", mean=(0.0, 0.0, 0.0),
                              std=(1.0, 1.0, 1.0), fill_color=0)
    white_strip = np.full((4, 16, 3), 255, np.uint8)
    batch = preprocess_batch([white_strip], config)[0]
    assert np.allclose(batch[:, 6:10, :], 1.0)
    assert np.allclose(batch[:, :6, :], 0.0) and np.allclose(batch[:, 10:, :], 0.0)


def test_open_clip_preprocess_dict_is_read():
    config = PreprocessConfig.from_open_clip({"size": 64, "mean": (0.5, 0.5, 0.5),
                                              "std": (0.25, 0.25, 0.25),
                                              "interpolation": "bilinear",
                                              "resize_mode": "squash"})
    assert config.size == (64, 64)
    assert config.mean == (0.5, 0.5, 0.5) and config.std == (0.25, 0.25, 0.25)
    assert config.interpolation == "bilinear" and config.resize_mode == "squash"


@pytest.mark.parametrize("bad", [np.zeros((8, 8), np.uint8), np.zeros((8, 8, 3), np.float32),
                                 np.zeros((8, 8, 4), np.uint8), np.zeros((0, 8, 3), np.uint8)])
def test_non_rgb_arrays_are_refused_with_their_shape(bad: np.ndarray):
    with pytest.raises(ImageDecodeError, match=r"HxWx3 uint8"):
        preprocess_batch([np.zeros((8, 8, 3), np.uint8), bad], PreprocessConfig(size=(8, 8)))


def test_image_threads_follow_the_encoder_threads_and_refuse_zero():
    before = cv2.getNumThreads()
    try:
        limit_image_threads(1)
        assert cv2.getNumThreads() == 1
        with pytest.raises(ClipStateError, match="image threads 0"):
            limit_image_threads(0)
        assert cv2.getNumThreads() == 1
    finally:
        cv2.setNumThreads(before)
