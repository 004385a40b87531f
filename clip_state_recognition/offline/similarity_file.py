"""Similarity files (``.npz``, METHOD.md section 9): optimisation without CLIP.

Fields of the file (NumPy arrays; strings as unicode arrays, nothing pickled):

| field | shape | meaning |
|---|---|---|
| ``prompts`` | (N,) str | prompt texts |
| ``polarity`` | (N,) int | +1 (describes the true state) / -1 |
| ``a_opt`` | (T, N) float | cosine similarities of the optimisation images |
| ``y_opt`` | (T,) int | labels of the optimisation images, +1 / -1, both present |
| ``a_eval``, ``y_eval`` | (T', N), (T',) | optional: the evaluation set |
| ``model`` | () str | optional: the model, e.g. ``ViT-B-32/openai`` |
| ``model_name``, ``model_pretrained``, ``model_checkpoint_sha256`` | () str | optional: the
  model's :class:`~clip_state_recognition.core.model_spec.ModelRef` (empty string = none) |
| ``model_weights_sha256`` | () str | optional: the ``ModelRef``'s weights fingerprint |
| ``ids_opt``, ``ids_eval`` | (T,), (T',) str | optional: image ids (file names) |
| ``task`` | () str | optional: the task name (default: the file's stem) |
"""

from __future__ import annotations

import os
from collections import Counter
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from clip_state_recognition.core.atomic_write import write_atomically
from clip_state_recognition.core.safe_documents import load_npz, shorten
from clip_state_recognition.errors import DocumentError, SimilarityFileError
from clip_state_recognition.core.model_spec import ModelRef

REQUIRED_FIELDS = ("prompts", "polarity", "a_opt", "y_opt")


def _frozen(array: NDArray) -> NDArray:
    copy = np.array(array, copy=True)
    copy.setflags(write=False)
    return copy


def _field_error(name: str, message: str) -> SimilarityFileError:
    return SimilarityFileError(f"field '{name}': {message}")


def _labels(name: str, values: ArrayLike) -> NDArray[np.int64]:
    array = np.asarray(values)
    if array.ndim != 1 or array.size == 0:
        raise _field_error(name, f"must be a non-empty vector, got shape {array.shape}")
    if array.dtype.kind not in "fiu" or not np.all(np.isin(array, (1, -1))):
        raise _field_error(name, "must hold only +1 (state true) and -1 (state false)")
    return _frozen(array.astype(np.int64))


def _similarities(name: str, values: ArrayLike | None, n_prompts: int, n_rows: int,
                  rows_field: str) -> NDArray[np.float64]:
    array = np.asarray(values)
    if array.dtype.kind not in "fiu":
        raise _field_error(name, f"must be real numbers, got dtype {array.dtype}")
    if array.ndim != 2 or array.shape[1] != n_prompts:
        raise _field_error(name, f"must be T x N with N = {n_prompts} prompts, got shape "
                           f"{array.shape}")
    if array.shape[0] != n_rows:
        raise _field_error(name, f"has {array.shape[0]} rows but '{rows_field}' has {n_rows} "
                           "labels")
    if not np.all(np.isfinite(array)):
        raise _field_error(name, "contains NaN or infinity")
    return _frozen(array.astype(np.float64))


def _ids(name: str, values: tuple[str, ...] | None, n_rows: int, prefix: str
         ) -> tuple[str, ...]:
    if values is None or len(values) == 0:
        return tuple(f"{prefix}/{index:04d}" for index in range(n_rows))
    ids = tuple(str(value) for value in values)
    if len(ids) != n_rows:
        raise _field_error(name, f"has {len(ids)} ids for {n_rows} images")
    return ids


@dataclass(frozen=True, eq=False)
class SimilaritySet:
    """Cached similarities of one task (the file's fields), validated on construction.

    Missing ids become ``opt/0000``, ...; ``ids_eval`` is empty without an evaluation set.
    """

    task: str
    prompts: tuple[str, ...]
    polarity: NDArray[np.int64]
    a_opt: NDArray[np.float64]
    y_opt: NDArray[np.int64]
    a_eval: NDArray[np.float64] | None = None
    y_eval: NDArray[np.int64] | None = None
    model: str | None = None
    ids_opt: tuple[str, ...] | None = None
    ids_eval: tuple[str, ...] | None = None
    model_ref: ModelRef | None = None

    def __post_init__(self) -> None:
        if not isinstance(self.task, str) or not self.task.strip():
            raise _field_error("task", "must be a non-empty string")
        prompts = tuple(self.prompts)
        if not prompts or not all(isinstance(text, str) and text.strip() for text in prompts):
            raise _field_error("prompts", "must be one or more non-empty strings")
        repeated = sorted(text for text, count in Counter(prompts).items() if count > 1)
        if repeated:
            raise _field_error("prompts", f"{shorten(repeated[0])} appears more than once; "
                               "each prompt text may appear once")
        n_prompts = len(prompts)
        set_field = object.__setattr__
        set_field(self, "prompts", prompts)
        polarity = _labels("polarity", self.polarity)
        if polarity.shape[0] != n_prompts:
            raise _field_error("polarity", f"has {polarity.shape[0]} values for {n_prompts} "
                               "prompts")
        set_field(self, "polarity", polarity)
        y_opt = _labels("y_opt", self.y_opt)
        if np.all(y_opt == 1) or np.all(y_opt == -1):
            raise _field_error("y_opt", "the optimisation set needs images of both states "
                               "(+1 and -1)")
        set_field(self, "y_opt", y_opt)
        set_field(self, "a_opt", _similarities("a_opt", self.a_opt, n_prompts, y_opt.size,
                                               "y_opt"))
        set_field(self, "ids_opt", _ids("ids_opt", self.ids_opt, y_opt.size, "opt"))
        if (self.a_eval is None) != (self.y_eval is None):
            missing = "y_eval" if self.y_eval is None else "a_eval"
            raise _field_error(missing, "a_eval and y_eval must be given together")
        if self.y_eval is None:
            if self.ids_eval:
                raise _field_error("ids_eval", "given without an evaluation set")
            set_field(self, "ids_eval", ())
        else:
            y_eval = _labels("y_eval", self.y_eval)
            set_field(self, "y_eval", y_eval)
            set_field(self, "a_eval", _similarities("a_eval", self.a_eval, n_prompts,
                                                    y_eval.size, "y_eval"))
            set_field(self, "ids_eval", _ids("ids_eval", self.ids_eval, y_eval.size, "eval"))
        if self.model is not None and not isinstance(self.model, str):
            raise _field_error("model", "must be a string")
        if self.model is None and self.model_ref is not None:
            set_field(self, "model", self.model_ref.describe())

    @property
    def n_prompts(self) -> int:
        """Number of prompts N."""
        return len(self.prompts)

    @property
    def has_eval(self) -> bool:
        """Whether an evaluation set is present."""
        return self.a_eval is not None


def save_similarities(sims: SimilaritySet, path: str | os.PathLike[str]) -> Path:
    """Write ``sims`` to ``path`` (an ``.npz``) atomically; returns the path."""
    target = Path(path)
    fields: dict[str, Any] = {  # Any: numpy.savez types its keywords as allow_pickle: bool
        "task": np.array(sims.task),
        "prompts": np.array(sims.prompts, dtype=np.str_),
        "polarity": np.asarray(sims.polarity, dtype=np.int64),
        "a_opt": np.asarray(sims.a_opt, dtype=np.float64),
        "y_opt": np.asarray(sims.y_opt, dtype=np.int64),
        "ids_opt": np.array(sims.ids_opt, dtype=np.str_),
    }
    if sims.has_eval:
        fields["a_eval"] = np.asarray(sims.a_eval, dtype=np.float64)
        fields["y_eval"] = np.asarray(sims.y_eval, dtype=np.int64)
        fields["ids_eval"] = np.array(sims.ids_eval, dtype=np.str_)
    if sims.model is not None:
        fields["model"] = np.array(sims.model)
    if sims.model_ref is not None:
        fields["model_name"] = np.array(sims.model_ref.name)
        fields["model_pretrained"] = np.array(sims.model_ref.pretrained or "")
        fields["model_checkpoint_sha256"] = np.array(sims.model_ref.checkpoint_sha256 or "")
        fields["model_weights_sha256"] = np.array(sims.model_ref.weights_sha256 or "")
    folder = target.parent
    if not folder.is_dir():
        raise SimilarityFileError(f"{target}: folder {folder} does not exist; create it first")
    try:
        write_atomically(target, lambda stream: np.savez(stream, **fields), binary=True)
    except OSError as error:
        raise SimilarityFileError(f"{target}: cannot write the similarity file: "
                                  f"{error.strerror or error}") from error
    return target


def _string(data: Mapping, name: str) -> str | None:
    if name not in data:
        return None
    value = data[name]
    if value.ndim != 0 or value.dtype.kind not in "US":
        raise _field_error(name, "must be a single string")
    return str(value)


def _strings(data: Mapping, name: str) -> tuple[str, ...] | None:
    if name not in data:
        return None
    value = data[name]
    if value.ndim != 1 or (value.size and value.dtype.kind not in "US"):
        raise _field_error(name, f"must be a vector of strings, got {value.dtype} "
                           f"{value.shape}")
    return tuple(str(item) for item in value)


def load_similarities(path: str | os.PathLike[str]) -> SimilaritySet:
    """Read and validate a similarity file; errors name the file and the field."""
    source = Path(path)
    if not source.is_file():
        raise SimilarityFileError(f"{source}: no such similarity file (make one with "
                                  "'clip-state embed')")
    try:
        # Any: each array's dtype is checked by SimilaritySet, not here.
        data: dict[str, Any] = load_npz(source)
    except DocumentError as error:
        raise SimilarityFileError(f"{source}: not a readable .npz similarity file: "
                                  f"{error.problem}") from error
    except OSError as error:
        raise SimilarityFileError(f"{source}: cannot read the similarity file: "
                                  f"{error.strerror or error}") from error
    try:
        missing = [name for name in REQUIRED_FIELDS if name not in data]
        if missing:
            raise _field_error(missing[0], f"missing; a similarity file needs "
                               f"{', '.join(REQUIRED_FIELDS)}")
        model_ref = None
        if model_name := _string(data, "model_name"):
            model_ref = ModelRef(
                name=model_name, pretrained=_string(data, "model_pretrained") or None,
                checkpoint_sha256=_string(data, "model_checkpoint_sha256") or None,
                weights_sha256=_string(data, "model_weights_sha256") or None)
        return SimilaritySet(prompts=_strings(data, "prompts") or (),
                             task=_string(data, "task") or source.stem,
                             polarity=data["polarity"], a_opt=data["a_opt"],
                             y_opt=data["y_opt"], a_eval=data.get("a_eval"),
                             y_eval=data.get("y_eval"), model=_string(data, "model"),
                             ids_opt=_strings(data, "ids_opt"),
                             ids_eval=_strings(data, "ids_eval"), model_ref=model_ref)
    except SimilarityFileError as error:
        raise SimilarityFileError(f"{source}: {error}") from error
