"""The package's error hierarchy: every message names what failed and says what to do."""

from __future__ import annotations


class ClipStateError(Exception):
    """Base class of every error this package raises on purpose."""


class ModelLoadError(ClipStateError):
    """A CLIP model or its weights could not be loaded."""


class DocumentError(ClipStateError):
    """A file is refused by ``core/safe_documents``: ``problem`` says why in one short line."""

    def __init__(self, problem: str):
        super().__init__(problem)
        self.problem = problem


class RecognizerFileError(ClipStateError):
    """A recognizer file is unreadable, invalid, or made for another model (``field``: dotted)."""

    def __init__(self, message: str, *, path: str | None = None, field: str | None = None):
        where = path or "<recognizer>"
        if field:
            where = f"{where}: field '{field}'"
        super().__init__(f"{where}: {message}")
        self.path = path
        self.field = field


class FieldInvalid(RecognizerFileError):
    """One value of a recognizer file or prompt spec broke one rule (``message``)."""

    def __init__(self, field_name: str | None, message: str, *, path: str | None = None):
        super().__init__(message, path=path, field=field_name)
        self.message = message

    def within(self, prefix: str | None = None, *, path: str | None = None) -> FieldInvalid:
        """The same error under the enclosing field ``prefix`` and/or in the file ``path``."""
        field_name = self.field
        if prefix:
            field_name = f"{prefix}.{field_name}" if field_name else prefix
        return FieldInvalid(field_name, self.message, path=path or self.path)


class DatasetError(ClipStateError):
    """A labelled image dataset (folder or bag) is missing, empty or unreadable."""


class SimilarityFileError(ClipStateError):
    """A similarity ``.npz`` file (METHOD.md section 9) is missing fields or inconsistent."""


class ImageDecodeError(ClipStateError):
    """An image message cannot be decoded (unknown encoding, wrong size, corrupt data)."""


class ImageFieldError(ImageDecodeError):
    """An image message cannot be decoded because of ``field`` (``fault``: a short stable name)."""

    def __init__(self, message: str, *, field: str, fault: str = "invalid",
                 source: str | None = None):
        where = f"{source}: " if source else ""
        super().__init__(f"{where}{field}: {message}")
        self.field = field
        self.fault = fault
        self.source = source


class BagError(ClipStateError):
    """A rosbag cannot be read or written, or lacks the requested topic."""


class OptimizationError(ClipStateError, ValueError):
    """The optimiser was given data it cannot fit (one class, no prompts, bad shapes)."""


class LabelRequestError(ClipStateError):
    """A request to the labelling page's server is invalid; it is answered with ``status``."""

    def __init__(self, message: str, *, status: int = 400):
        super().__init__(message)
        self.status = status


class EncoderServerError(ClipStateError):
    """A remote encoder (a Triton server) refused a request or answered something unusable."""

    retryable = False

    def __init__(self, message: str, *, url: str):
        super().__init__(message)
        self.url = url


class EncoderUnavailableError(EncoderServerError):
    """The encoder server cannot be reached now (down, restarting, overloaded): retry later."""

    retryable = True


class EncoderTimeoutError(EncoderUnavailableError):
    """The encoder server did not answer within the request timeout (slow or overloaded)."""


class ServeError(ClipStateError):
    """The encoder server (``clip-state serve``) cannot start in this environment."""


class EncoderFallbackWarning(RuntimeWarning):
    """The requested image-encoder backend could not be used; torch fp32 runs instead."""
