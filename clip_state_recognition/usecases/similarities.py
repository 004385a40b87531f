"""From labelled images and prompts to a similarity set: embed in batches, one product.

``clip-state embed`` calls :func:`compute_similarities` on a labelled folder; the result is
what :func:`~clip_state_recognition.usecases.fitting.fit_recognizers` fits on (METHOD.md
section 9). The image-text product itself is
:func:`~clip_state_recognition.core.embedders.image_text_similarities`, the one the live bank
uses.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence

import numpy as np
from numpy.typing import ArrayLike, NDArray

from clip_state_recognition.core.embedders import (ClipLikeEmbedder, ImageEmbedder,
                                                   image_text_similarities)
from clip_state_recognition.errors import DatasetError
from clip_state_recognition.offline.dataset import (ImageFolderDataset, LabelledFile,
                                                    iter_image_batches, labels_of)
from clip_state_recognition.offline.similarity_file import SimilaritySet

DEFAULT_BATCH_SIZE = 32
"""Images per forward pass."""


def similarities_of_images(image_batches: Iterable[Sequence[NDArray[np.uint8]]], *,
                           embedder: ImageEmbedder, text_embeddings: ArrayLike
                           ) -> NDArray[np.float64]:
    """``T x N`` cosine similarities of images, embedded batch by batch, to ``N`` prompts.

    Args:
        image_batches: HxWx3 uint8 RGB images, in batches (one forward pass each).
        embedder: The image encoder.
        text_embeddings: ``(N, D)`` prompt embeddings of the same model.
    """
    text = np.asarray(text_embeddings, dtype=np.float64)
    rows = [image_text_similarities(embedder.embed_images(list(images)), text)
            for images in image_batches]
    if not rows:
        return np.zeros((0, text.shape[0]), dtype=np.float64)
    return np.concatenate(rows, axis=0)


def files_similarities(files: Sequence[LabelledFile], *, embedder: ImageEmbedder,
                       text_embeddings: ArrayLike,
                       batch_size: int = DEFAULT_BATCH_SIZE) -> NDArray[np.float64]:
    """``T x N`` similarities of labelled image files (decoded ``batch_size`` at a time)."""
    return similarities_of_images((images for _, images in
                                   iter_image_batches(files, batch_size=batch_size)),
                                  embedder=embedder, text_embeddings=text_embeddings)


def compute_similarities(dataset: ImageFolderDataset, *, task: str, prompts: Sequence[str],
                         polarity: ArrayLike, embedder: ClipLikeEmbedder,
                         batch_size: int = DEFAULT_BATCH_SIZE) -> SimilaritySet:
    """The similarity set of a labelled folder and a prompt set.

    Args:
        dataset: The scanned folder (:func:`~clip_state_recognition.offline.dataset.
            scan_image_folder_dataset`); its ``eval/`` split is optional.
        task: The task name the file records.
        prompts: The prompt texts.
        polarity: ``+1``/``-1`` per prompt.
        embedder: The CLIP model (its ``model_ref`` is recorded).
        batch_size: Images per forward pass.

    Returns:
        The :class:`~clip_state_recognition.offline.similarity_file.SimilaritySet`.

    Raises:
        DatasetError: A batch size below 1 or an image that does not decode.
        SimilarityFileError: The prompts or labels are inconsistent.
    """
    if batch_size < 1:
        raise DatasetError(f"--batch-size must be at least 1, got {batch_size}")
    text_embeddings = embedder.embed_texts(list(prompts))

    def split(files: Sequence[LabelledFile]) -> NDArray[np.float64]:
        return files_similarities(files, embedder=embedder, text_embeddings=text_embeddings,
                                  batch_size=batch_size)

    a_eval = y_eval = ids_eval = None
    if dataset.eval is not None:
        a_eval, y_eval = split(dataset.eval), labels_of(dataset.eval)
        ids_eval = tuple(entry.id for entry in dataset.eval)
    return SimilaritySet(
        task=task, prompts=tuple(prompts), polarity=np.asarray(polarity),
        a_opt=split(dataset.opt), y_opt=labels_of(dataset.opt), a_eval=a_eval, y_eval=y_eval,
        model=embedder.model_ref.describe(), ids_opt=tuple(entry.id for entry in dataset.opt),
        ids_eval=ids_eval, model_ref=embedder.model_ref)
