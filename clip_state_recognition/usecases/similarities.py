"""From labelled images and prompts to a similarity set (``clip-state embed``)."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from numpy.typing import ArrayLike, NDArray

from clip_state_recognition.core.embedders import ClipLikeEmbedder, image_text_similarities
from clip_state_recognition.errors import DatasetError
from clip_state_recognition.offline.dataset import (ImageFolderDataset, LabelledFile,
                                                    iter_image_batches, labels_of)
from clip_state_recognition.offline.similarity_file import SimilaritySet

DEFAULT_BATCH_SIZE = 32


def compute_similarities(dataset: ImageFolderDataset, *, task: str, prompts: Sequence[str],
                         polarity: ArrayLike, embedder: ClipLikeEmbedder,
                         batch_size: int = DEFAULT_BATCH_SIZE) -> SimilaritySet:
    """The similarity set of a labelled folder and a prompt set (``DatasetError``: bad image)."""
    if batch_size < 1:
        raise DatasetError(f"--batch-size must be at least 1, got {batch_size}")
    text = np.asarray(embedder.embed_texts(list(prompts)), dtype=np.float64)

    def split(files: Sequence[LabelledFile]) -> NDArray[np.float64]:
        rows = [image_text_similarities(embedder.embed_images(list(images)), text)
                for _, images in iter_image_batches(files, batch_size=batch_size)]
        if not rows:
            return np.zeros((0, text.shape[0]), dtype=np.float64)
        return np.concatenate(rows, axis=0)

    a_eval = y_eval = ids_eval = None
    if dataset.eval is not None:
        a_eval, y_eval = split(dataset.eval), labels_of(dataset.eval)
        ids_eval = tuple(entry.id for entry in dataset.eval)
    return SimilaritySet(
        task=task, prompts=tuple(prompts), polarity=np.asarray(polarity),
        a_opt=split(dataset.opt), y_opt=labels_of(dataset.opt), a_eval=a_eval, y_eval=y_eval,
        model=embedder.model_ref.describe(), ids_opt=tuple(entry.id for entry in dataset.opt),
        ids_eval=ids_eval, model_ref=embedder.model_ref)
