"""Similarity files (METHOD.md section 9): round trip, interoperability and validation."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from clip_state_recognition.offline import similarity_file
from clip_state_recognition.errors import SimilarityFileError
from clip_state_recognition.core.model_spec import ModelRef
from clip_state_recognition.offline.similarity_file import (SimilaritySet, load_similarities,
                                                    save_similarities)

PROMPTS = ("an open door", "a closed door", "the open gate")


def example(**changes: object) -> SimilaritySet:
    rng = np.random.default_rng(0)
    fields: dict[str, object] = dict(
        task="room_door", prompts=PROMPTS, polarity=np.array([1, -1, 1]),
        a_opt=rng.uniform(0.1, 0.3, (4, 3)), y_opt=np.array([1, 1, -1, -1]),
        a_eval=rng.uniform(0.1, 0.3, (2, 3)), y_eval=np.array([1, -1]),
        ids_opt=("opt/true/a.png", "opt/true/b.png", "opt/false/c.png", "opt/false/d.png"),
        ids_eval=("eval/true/e.png", "eval/false/f.png"),
        model_ref=ModelRef("ViT-B-32", "openai", None))
    fields.update(changes)
    return SimilaritySet(**fields)  # type: ignore[arg-type]


def test_round_trip_keeps_every_field(tmp_path: Path) -> None:
    original = example()
    path = save_similarities(original, tmp_path / "sims.npz")
    loaded = load_similarities(path)
    assert loaded.task == "room_door"
    assert loaded.prompts == PROMPTS
    np.testing.assert_array_equal(loaded.polarity, original.polarity)
    np.testing.assert_array_equal(loaded.a_opt, original.a_opt)
    np.testing.assert_array_equal(loaded.y_opt, original.y_opt)
    np.testing.assert_array_equal(loaded.a_eval, original.a_eval)
    np.testing.assert_array_equal(loaded.y_eval, original.y_eval)
    assert loaded.ids_opt == original.ids_opt and loaded.ids_eval == original.ids_eval
    assert loaded.model == "ViT-B-32/openai"
    assert loaded.model_ref == ModelRef("ViT-B-32", "openai", None)
    assert [p.name for p in tmp_path.iterdir()] == ["sims.npz"]  # no temporary left


def test_round_trip_without_an_evaluation_set(tmp_path: Path) -> None:
    loaded = load_similarities(save_similarities(
        example(a_eval=None, y_eval=None, ids_eval=None, model_ref=None), tmp_path / "s.npz"))
    assert not loaded.has_eval and loaded.a_eval is None and loaded.ids_eval == ()
    assert loaded.model is None and loaded.model_ref is None


def test_a_plain_numpy_file_with_the_required_fields_loads(tmp_path: Path) -> None:
    path = tmp_path / "kitchen_clean.npz"
    np.savez(path, prompts=np.array(["a clean kitchen", "a dirty kitchen"]),
             polarity=np.array([1, -1]), a_opt=np.array([[0.3, 0.2], [0.2, 0.3]]),
             y_opt=np.array([1, -1]))
    loaded = load_similarities(path)
    assert loaded.task == "kitchen_clean"  # the file's stem
    assert loaded.ids_opt == ("opt/0000", "opt/0001")


def save_raw(path: Path, **fields: object) -> Path:
    base = {"prompts": np.array(PROMPTS), "polarity": np.array([1, -1, 1]),
            "a_opt": np.full((4, 3), 0.2), "y_opt": np.array([1, 1, -1, -1])}
    base.update(fields)
    np.savez(path, **{key: value for key, value in base.items() if value is not None})
    return path


@pytest.mark.parametrize(("fields", "field", "message"), [
    ({"a_opt": np.full((4, 2), 0.2)}, "a_opt", "N = 3 prompts"),
    ({"a_opt": np.full((5, 3), 0.2)}, "a_opt", "5 rows"),
    ({"y_opt": np.array([1, 1, 0, -1])}, "y_opt", r"\+1"),
    ({"y_opt": np.array([1, 1, 1, 1])}, "y_opt", "both states"),
    ({"polarity": np.array([1, -1])}, "polarity", "2 values for 3 prompts"),
    ({"a_opt": np.array([[0.2, np.nan, 0.2]] * 4)}, "a_opt", "NaN"),
    ({"a_eval": np.full((2, 3), 0.2)}, "y_eval", "together"),
    ({"a_eval": np.full((2, 4), 0.2), "y_eval": np.array([1, -1])}, "a_eval", "N = 3"),
    ({"polarity": None}, "polarity", "missing"),
    ({"prompts": np.array(["a", "b", "a"])}, "prompts", "more than once"),
])
def test_inconsistent_files_name_the_file_and_field(tmp_path: Path, fields: dict,
                                                     field: str, message: str) -> None:
    path = save_raw(tmp_path / "bad.npz", **fields)
    with pytest.raises(SimilarityFileError, match=message) as caught:
        load_similarities(path)
    assert str(caught.value).startswith(f"{path}: field '{field}'")


def test_a_file_that_is_not_an_npz_is_reported(tmp_path: Path) -> None:
    path = tmp_path / "sims.npz"
    path.write_text("not a zip archive")
    with pytest.raises(SimilarityFileError, match="not a readable .npz"):
        load_similarities(path)
    with pytest.raises(SimilarityFileError, match="clip-state embed"):
        load_similarities(tmp_path / "missing.npz")


def test_a_failed_save_leaves_the_old_file_and_no_temporary(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    path = save_similarities(example(), tmp_path / "sims.npz")
    before = path.read_bytes()

    def disk_full(*args: object, **kwargs: object) -> None:
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(similarity_file.np, "savez", disk_full)
    with pytest.raises(SimilarityFileError, match="No space left"):
        save_similarities(example(task="other"), path)
    assert path.read_bytes() == before
    assert [p.name for p in tmp_path.iterdir()] == ["sims.npz"]


def test_saving_into_a_missing_folder_fails_clearly(tmp_path: Path) -> None:
    with pytest.raises(SimilarityFileError, match="does not exist"):
        save_similarities(example(), tmp_path / "nowhere" / "sims.npz")
    assert list(tmp_path.iterdir()) == []


def test_arrays_of_a_set_are_read_only() -> None:
    sims = example()
    with pytest.raises(ValueError):
        sims.a_opt[0, 0] = 1.0
