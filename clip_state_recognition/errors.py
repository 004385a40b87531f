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


class DocumentError(ClipStateError):
    """A file is refused before its content is trusted: too large, not a regular file, not
    valid YAML or JSON, nested too deep, or expanding too far through aliases.

    Raised by ``core/safe_documents``; each reader re-raises it as its own error (naming the
    file), so callers see :class:`RecognizerFileError`, :class:`DatasetError`, ...

    Attributes:
        problem: What is wrong, in one short line, without the file name.
    """

    def __init__(self, problem: str):
        super().__init__(problem)
        self.problem = problem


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


class FieldInvalid(RecognizerFileError):
    """One value of a recognizer file or prompt spec broke one rule.

    Each rule lives in one place: the checks of the dataclass that holds the value
    (``Prompt``, ``Provenance``, ``Recognizer``, ``PromptSpec``) raise this with the field
    relative to that dataclass; a loader re-raises it with :meth:`within`, naming the
    enclosing field and the file. It is a :class:`RecognizerFileError`, so a dataclass built
    in code fails with the same message.

    Attributes:
        field_name: The dotted field (``None`` if the whole document failed).
        message: What is wrong and what to do, without the file and field.
    """

    def __init__(self, field_name: str | None, message: str, *, path: str | None = None):
        super().__init__(message, path=path, field=field_name)
        self.field_name = field_name
        self.message = message

    def within(self, prefix: str | None = None, *, path: str | None = None) -> FieldInvalid:
        """The same error under the enclosing field ``prefix`` and/or in the file ``path``."""
        field_name = self.field_name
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
    """An image message cannot be decoded because of one field.

    Attributes:
        field: The message field at fault: ``encoding``, ``format``, ``height``, ``width``,
            ``step`` or ``data``.
        fault: A short stable name of what is wrong (``unsupported``, ``empty``, ``too-large``,
            ``size-mismatch``, ``truncated``, ``corrupt``, ...); callers group (and throttle)
            reports by ``field`` and ``fault``.
        source: The topic or file named in the message, if any.
    """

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
    """A request to the labelling page's server is invalid; it is answered with ``status``.

    Attributes:
        status: The HTTP status code of the answer (4xx).
    """

    def __init__(self, message: str, *, status: int = 400):
        super().__init__(message)
        self.status = status


class EncoderServerError(ClipStateError):
    """A remote encoder (a Triton server) refused a request or answered something unusable.

    Not worth retrying as it is: the server serves another model, lacks the encoder models,
    or rejected the input. :class:`EncoderUnavailableError` is the retryable kind.

    Attributes:
        url: The server's address, as the client was given it.
        retryable: Whether the same request may succeed later without any change.
    """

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
