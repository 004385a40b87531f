"""The fixture scene renderer, captions, datasets and ``clip-state render``."""

from __future__ import annotations

import numpy as np
import pytest

from clip_state_recognition.cli.main import main as cli_main
from clip_state_recognition.fixture import (DOOR_FAMILIES, FAMILIES, render_frame,
                                            render_scene, render_scene_with_content)
from clip_state_recognition.fixture.captions import (PREFIXES, ZERO_SHOT_PROMPTS, caption,
                                                     zero_shot_prompts)
from clip_state_recognition.fixture.datasets import TASKS, render_split, task_by_name


def _difference(first: np.ndarray, second: np.ndarray) -> float:
    return float(np.abs(first.astype(np.int16) - second.astype(np.int16)).mean())


@pytest.mark.parametrize("family", FAMILIES)
def test_render_is_deterministic_per_seed_and_rgb_uint8(family: str) -> None:
    first = render_scene(family, True, seed=11)
    again = render_scene(family, True, seed=11)
    other_seed = render_scene(family, True, seed=12)
    assert first.shape == (128, 128, 3) and first.dtype == np.uint8
    assert np.array_equal(first, again)
    assert _difference(first, other_seed) > 3.0


@pytest.mark.parametrize("family", FAMILIES)
def test_the_two_states_differ_in_the_same_scene(family: str) -> None:
    for seed in (1, 2, 3):
        opened = render_scene(family, True, seed=seed, size=64)
        closed = render_scene(family, False, seed=seed, size=64)
        changed = np.abs(opened.astype(np.int16) - closed.astype(np.int16)).max(axis=2) > 40
        # The cue covers a visible area at 64x64 (several pixels wide), not a speck.
        assert changed.sum() >= 12, f"{family} seed {seed}: states differ in {changed.sum()} px"


@pytest.mark.parametrize("family", FAMILIES)
def test_shifted_domain_and_difficulty_change_the_image(family: str) -> None:
    plain = render_scene(family, False, seed=5)
    shifted = render_scene(family, False, seed=5, shift=True)
    hard = render_scene(family, False, seed=5, difficulty=1.0)
    assert _difference(plain, shifted) > 8.0
    assert _difference(plain, hard) > 3.0


def test_sizes_and_camera_frames() -> None:
    small = render_scene("light", True, seed=0, size=64)
    frame = render_frame("light", True, seed=0)
    assert small.shape == (64, 64, 3)
    assert frame.shape == (480, 640, 3) and frame.dtype == np.uint8
    centre = frame[:, 80:560]
    assert _difference(centre, render_scene("light", True, seed=0, size=480)) < 1.0


def test_unknown_family_and_tiny_size_are_rejected() -> None:
    with pytest.raises(ValueError, match="unknown scene family 'sofa'"):
        render_scene("sofa", True, seed=0)
    with pytest.raises(ValueError, match="at least 16"):
        render_scene("light", True, seed=0, size=8)


def test_captions_name_the_state_and_never_the_held_out_wording() -> None:
    rng = np.random.default_rng(0)
    scene = render_scene_with_content("room_door", True, seed=3)
    captions = [caption(scene, rng) for _ in range(500)]
    assert any("open" in text for text in captions)
    assert not any("closed" in text or "shut" in text for text in captions)
    assert any(text.startswith(PREFIXES) for text in captions)
    assert any("wall" in text or "floor" in text for text in captions)
    for family in FAMILIES:
        scene = render_scene_with_content(family, False, seed=1)
        texts = {caption(scene, rng) for _ in range(300)}
        assert not texts & set(ZERO_SHOT_PROMPTS[family])
        assert not any("photo" in text for text in texts)
        true_prompt, false_prompt = zero_shot_prompts(family)
        assert true_prompt != false_prompt


def test_datasets_have_the_papers_sizes_and_distinct_scenes() -> None:
    task = task_by_name("handbag")
    d_opt = render_split(task, "opt", size=64)
    d_eval = render_split(task, "eval", size=64)
    assert len(d_opt.images) == len(d_eval.images) == 20
    assert list(d_opt.labels) == [1] * 10 + [-1] * 10
    assert not set(d_opt.ids) & set(d_eval.ids)
    again = render_split(task, "opt", size=64)
    assert all(np.array_equal(a, b) for a, b in zip(d_opt.images, again.images))
    doors = render_split(task_by_name("various_doors"), "opt", size=32)
    assert len(doors.images) == 80
    assert {identifier.split("/")[2].rsplit("_", 1)[0] for identifier in doors.ids} == set(
        DOOR_FAMILIES)
    assert len(TASKS) == 12


def test_render_command_writes_pngs(tmp_path, capsys) -> None:
    import cv2
    code = cli_main(["render", "--family", "water", "--state", "false", "--n", "3", "--seed",
                     "7", "--out", str(tmp_path), "--shift", "--size", "64"])
    assert code == 0
    files = sorted(path.name for path in tmp_path.iterdir())
    assert files == ["water_false_7.png", "water_false_8.png", "water_false_9.png"]
    written = cv2.cvtColor(cv2.imread(str(tmp_path / "water_false_8.png")), cv2.COLOR_BGR2RGB)
    assert np.array_equal(written, render_scene("water", False, seed=8, shift=True, size=64))
    assert "wrote 3 images" in capsys.readouterr().out


def test_render_command_rejects_a_bad_count(tmp_path, capsys) -> None:
    code = cli_main(["render", "--family", "light", "--state", "true", "--n", "0", "--out",
                     str(tmp_path)])
    assert code == 2
    assert "--n must be at least 1" in capsys.readouterr().err


def test_written_datasets_are_labelled_folders_for_clip_state_embed(tmp_path) -> None:
    from clip_state_recognition.offline.dataset import scan_image_folder_dataset
    from clip_state_recognition.fixture.datasets import write_task_dataset

    folder = write_task_dataset(task_by_name("light"), tmp_path, size=32)
    dataset = scan_image_folder_dataset(folder)
    assert len(dataset.opt) == len(dataset.eval) == 20
    assert sorted({item.label for item in dataset.opt}) == [-1, 1]
