"""The package's error hierarchy.

Every message names the file, field, topic or model that failed and says what to do.
Library code raises these and never logs; command-line tools and the node turn them
into one line for the user.
"""

from __future__ import annotations


class ClipStateError(Exception):
    """Base class of every error this package raises on purpose."""


class ModelLoadError(ClipStateError):
    """A CLIP model or its weights could not be loaded."""


class RecognizerFileError(ClipStateError):
    """A recognizer file is unreadable, invalid, or made for another model.

    Attributes:
        path: The file that failed (``None`` for an in-memory document).
        field: The dotted field that failed, e.g. ``prompts[2].weight`` (``None`` if the
            whole document failed).
    """

    def __init__(self, message: str, *, path: str | None = None, field: str | None = None):
        where = path or "<recognizer>"
        if field:
            where = f"{where}: field '{field}'"
        super().__init__(f"{where}: {message}")
        self.path = path
        self.field = field


class DatasetError(ClipStateError):
    """A labelled image dataset (folder or bag) is missing, empty or unreadable."""


class SimilarityFileError(ClipStateError):
    """A similarity ``.npz`` file (METHOD.md section 9) is missing fields or inconsistent."""


class ImageDecodeError(ClipStateError):
    """An image message cannot be decoded (unknown encoding, wrong size, corrupt data)."""


class BagError(ClipStateError):
    """A rosbag cannot be read or written, or lacks the requested topic."""


class OptimizationError(ClipStateError, ValueError):
    """The optimiser was given data it cannot fit (one class, no prompts, bad shapes)."""


class EncoderFallbackWarning(RuntimeWarning):
    """The requested image-encoder backend could not be used; torch fp32 runs instead."""
