"""Loading the node's recognizers for an encoder, and the info lines that report it."""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

from clip_state_recognition.core.bank import RecognizerBank
from clip_state_recognition.core.embedders import ClipLikeEmbedder
from clip_state_recognition.core.recognizer_file import Recognizer, load_recognizers
from clip_state_recognition.errors import ClipStateError
from clip_state_recognition.usecases.encoder_setup import EncoderSummary, split_by_bundle


@dataclass(frozen=True)
class RecognizerLoad:
    """The valid recognizers, one line per rejected one, and why none can run (or ``""``)."""

    recognizers: list[Recognizer]
    rejected: list[str]
    problem: str = ""

    def require(self) -> list[Recognizer]:
        """The valid recognizers; ``ClipStateError`` when none is."""
        if self.problem:
            raise ClipStateError(self.problem)
        return self.recognizers


def read_recognizers(paths: Sequence[Path], embedder: ClipLikeEmbedder, *,
                     error: Callable[[str], object],
                     warning: Callable[[str], object]) -> RecognizerLoad:
    """Load the files for ``embedder``'s model, logging each rejected and unfitted one."""
    model = embedder.model_ref
    recognizers, errors = load_recognizers(paths, expected_model=model)
    recognizers, refused = split_by_bundle(recognizers, embedder)
    rejected = [str(problem) for problem in errors] + refused
    for problem in rejected:
        error(f"recognizer skipped: {problem}")
    for recognizer in recognizers:
        if not recognizer.fitted:
            warning(f"recognizer '{recognizer.name}' ({recognizer.source}) is not fitted: its "
                    "threshold is a placeholder; fit it on labelled images (clip-state "
                    "optimize) before trusting it")
    if recognizers:
        return RecognizerLoad(recognizers, rejected)
    listed = ", ".join(str(path) for path in paths) or "(none given)"
    return RecognizerLoad(recognizers, rejected, problem=(
        f"no valid recognizer in {listed} for model {model.describe()}"
        + (f" ({len(errors)} rejected, see above)" if errors else "")
        + "; set the recognizers parameter to recognizer files or folders"))


def recognizers_problem(paths: Sequence[Path], embedder: ClipLikeEmbedder) -> str | None:
    """Why ``paths`` would load no recognizer for ``embedder`` (``None``: they load), unlogged."""
    recognizers, errors = load_recognizers(paths, expected_model=embedder.model_ref)
    recognizers, refused = split_by_bundle(recognizers, embedder)
    return None if recognizers else "no valid recognizer: " + " | ".join(
        [str(error) for error in errors] + refused)


def running_line(embedder: ClipLikeEmbedder, bank: RecognizerBank, summary: EncoderSummary) -> str:
    """What the node logs when it starts scoring with ``embedder`` and ``bank``."""
    threads = f", {summary.threads} thread(s)" if summary.threads else ""
    where = f" at {summary.url}" if summary.url else ""
    encoded = getattr(embedder, "prompts_encoded", None)
    prompts = (f"{encoded} prompt(s) encoded" if getattr(embedder, "prompts", None) is None
               else f"{len(bank.prompt_texts)} prompt(s) from the bundle"
               + (f" ({encoded} encoded by a child process)" if encoded else ""))
    cpu = f" on {summary.cpu}" if summary.cpu else ""
    rejected = f"; encoders not chosen: {summary.rejected}" if summary.rejected else ""
    return (f"model {embedder.model_ref.describe()} on {summary.device}{where} (backend "
            f"{summary.backend} {summary.precision}{threads}{cpu}); {len(bank)} "
            f"recognizer(s), {prompts}: {', '.join(bank.names)}{rejected}")


def reload_line(bank: RecognizerBank, *, encoded: int, rejected: Sequence[str]) -> str:
    """The answer of a successful reload: what runs, how many prompts were newly encoded."""
    message = (f"loaded {len(bank)} recognizer(s): {', '.join(bank.names)}; "
               f"{len(bank.prompt_texts)} prompt(s), {encoded} newly encoded, "
               f"{len(bank.prompt_texts) - encoded} cached")
    if rejected:
        message += f"; {len(rejected)} rejected: " + " | ".join(rejected)
    return message
