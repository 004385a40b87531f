"""Labelled image folders: the optimisation and evaluation sets of METHOD.md section 7.

Layout (``eval/`` is optional; every class folder holds at least one image)::

    DATASET/
      opt/true/   images where the state is true  (label +1)
      opt/false/  images where the state is false (label -1)
      eval/true/
      eval/false/

Images are ``.png``, ``.jpg``, ``.jpeg``, ``.bmp`` or ``.webp`` files (any case), read with
OpenCV into HxWx3 ``uint8`` RGB arrays. Hidden files (``.name``) are skipped; any other
file or folder inside a class folder is an error, not silently dropped.
"""

from __future__ import annotations

import os
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
from numpy.typing import NDArray

from clip_state_recognition.errors import DatasetError

IMAGE_SUFFIXES: tuple[str, ...] = (".png", ".jpg", ".jpeg", ".bmp", ".webp")
CLASS_FOLDERS: tuple[tuple[str, int], ...] = (("true", 1), ("false", -1))
SPLITS: tuple[str, ...] = ("opt", "eval")
LAYOUT_HINT = ("expected DATASET/opt/true, DATASET/opt/false (and optionally DATASET/eval/"
               "true, DATASET/eval/false), each with at least one "
               f"{'/'.join(suffix[1:] for suffix in IMAGE_SUFFIXES)} image")


@dataclass(frozen=True)
class LabelledFile:
    """One image file of a dataset: ``id`` is its path relative to the root, ``label`` +1/-1."""

    id: str
    path: Path
    label: int


@dataclass(frozen=True)
class ImageFolderDataset:
    """The checked layout of a labelled folder dataset (images not yet decoded).

    Each split lists true then false files, each sorted by name; ``eval`` is ``None`` without
    an ``eval/`` folder.
    """

    root: Path
    opt: tuple[LabelledFile, ...]
    eval: tuple[LabelledFile, ...] | None

    def split(self, name: str) -> tuple[LabelledFile, ...] | None:
        """The files of split ``name`` (``"opt"`` or ``"eval"``)."""
        if name not in SPLITS:
            raise DatasetError(f"unknown split '{name}': use one of {', '.join(SPLITS)}")
        return self.opt if name == "opt" else self.eval


def labels_of(files: Sequence[LabelledFile]) -> NDArray[np.int64]:
    """The labels of ``files`` as an int vector."""
    return np.array([entry.label for entry in files], dtype=np.int64)


def _class_files(root: Path, split: str, class_name: str, label: int) -> list[LabelledFile]:
    folder = root / split / class_name
    if not folder.is_dir():
        raise DatasetError(f"{folder}: missing folder of images where the state is {class_name}; "
                           f"{LAYOUT_HINT}")
    files = []
    for path in sorted(folder.iterdir()):
        if path.name.startswith("."):
            continue
        if path.is_dir():
            raise DatasetError(f"{path}: unexpected folder inside a class folder; put images "
                               f"directly in {folder}")
        if path.suffix.lower() not in IMAGE_SUFFIXES:
            raise DatasetError(f"{path}: not an image file (accepted: "
                               f"{', '.join(IMAGE_SUFFIXES)}); move it out of the dataset")
        files.append(LabelledFile(id=f"{split}/{class_name}/{path.name}", path=path,
                                  label=label))
    if not files:
        raise DatasetError(f"{folder}: no images; every class needs at least one image "
                           f"({LAYOUT_HINT})")
    return files


def _split_files(root: Path, split: str) -> tuple[LabelledFile, ...]:
    return tuple(entry for class_name, label in CLASS_FOLDERS
                 for entry in _class_files(root, split, class_name, label))


def scan_image_folder_dataset(root: str | os.PathLike[str], *,
                              require_opt: bool = True) -> ImageFolderDataset:
    """Check a dataset's layout and list its files, without decoding them.

    Args:
        require_opt: Whether ``opt/`` must exist; without, either split will do.
    """
    folder = Path(root)
    if not folder.is_dir():
        raise DatasetError(f"{folder}: no such dataset folder; {LAYOUT_HINT}")
    has_opt = (folder / "opt").is_dir()
    if require_opt and not has_opt:
        raise DatasetError(f"{folder}: has no 'opt' folder; {LAYOUT_HINT}")
    if not has_opt and not (folder / "eval").is_dir():
        raise DatasetError(f"{folder}: has neither an 'opt' nor an 'eval' folder; "
                           f"{LAYOUT_HINT}")
    opt = _split_files(folder, "opt") if has_opt else ()
    evaluation = _split_files(folder, "eval") if (folder / "eval").is_dir() else None
    return ImageFolderDataset(root=folder, opt=opt, eval=evaluation)


def read_image(path: str | os.PathLike[str]) -> NDArray[np.uint8]:
    """Read an image file into an HxWx3 ``uint8`` RGB array (grey expanded, alpha dropped)."""
    source = Path(path)
    try:
        data = np.fromfile(source, dtype=np.uint8)
    except OSError as error:
        raise DatasetError(f"{source}: cannot read the image file: "
                           f"{error.strerror or error}") from error
    image = cv2.imdecode(data, cv2.IMREAD_COLOR) if data.size else None
    if image is None or image.ndim != 3 or image.shape[2] != 3 or image.size == 0:
        raise DatasetError(f"{source}: not a decodable image (corrupt or not really "
                           f"{source.suffix.lower()[1:] or 'an image'}); replace or remove it")
    return np.ascontiguousarray(cv2.cvtColor(image, cv2.COLOR_BGR2RGB), dtype=np.uint8)


def iter_image_batches(files: Sequence[LabelledFile], *, batch_size: int = 32
                       ) -> Iterator[tuple[tuple[LabelledFile, ...], list[NDArray[np.uint8]]]]:
    """Decode ``files`` in ``(files, images)`` batches of at most ``batch_size`` images."""
    if batch_size < 1:
        raise DatasetError(f"batch size must be at least 1, got {batch_size}")
    for start in range(0, len(files), batch_size):
        batch = tuple(files[start:start + batch_size])
        yield batch, [read_image(entry.path) for entry in batch]
