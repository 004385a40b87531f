"""The child process of :mod:`clip_state_recognition.usecases.prepared_encoder` (not a command).

::

    python -m clip_state_recognition.cli.prepare_encoder bundle FOLDER ERROR_FILE
    python -m clip_state_recognition.cli.prepare_encoder texts FOLDER PROMPTS OUT_NPY ERROR_FILE

``bundle`` chooses the image encoder for ``FOLDER/request.json`` as ``ClipEmbedder`` does
and writes its bundle and ``choice.json`` into ``FOLDER``; ``texts`` encodes the prompts of
``PROMPTS`` (a JSON list) into ``OUT_NPY``. A package error goes to ``ERROR_FILE`` (exit 1).
"""

from __future__ import annotations

import json
import sys
import time
import warnings
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from clip_state_recognition.core.atomic_write import write_atomically
from clip_state_recognition.core.embedding import ClipEmbedder
from clip_state_recognition.core.encoders.onnx_export import ensure_onnx
from clip_state_recognition.core.encoders.selection import encoder_cache_for
from clip_state_recognition.core.recognizer_file import load_recognizers
from clip_state_recognition.errors import ClipStateError, EncoderFallbackWarning
from clip_state_recognition.fixture.check_frames import check_frames_from
from clip_state_recognition.serving.bundle_export import write_bundle
from clip_state_recognition.usecases.prepared_encoder import (CHOICE_FILE, REQUEST_FILE,
                                                              PrepareRequest, PreparedChoice,
                                                              spec_of)


def _request(folder: Path) -> PrepareRequest:
    # Written by prepare_request (json.loads is untyped); only its kind is checked here.
    request: PrepareRequest = json.loads((folder / REQUEST_FILE).read_text(encoding="utf-8"))
    if not isinstance(request, dict):
        raise ClipStateError(f"{folder / REQUEST_FILE}: not a JSON object")
    return request


def prepare_bundle(folder: Path) -> PreparedChoice:
    """Choose the encoder for ``folder``'s request and write its bundle and choice."""
    started = time.monotonic()
    request = _request(folder)
    # The node's own load reports broken files.
    recognizers, _ = load_recognizers([Path(name) for name in request["recognizers"]])
    frames_path = request["parity_frames"]
    frames = (check_frames_from(None if frames_path is None else Path(frames_path))
              if recognizers and request["precision"] != "fp32" else [])
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", EncoderFallbackWarning)
        embedder = ClipEmbedder(spec_of(request), device=request["device"],
                                precision=request["precision"], backend=request["backend"],
                                threads=request["threads"], cache_dir=request["cache_dir"],
                                parity_recognizers=recognizers, check_frames=frames)
    choice = embedder.encoder_choice
    if choice.backend != "torch":
        tower = "int8" if choice.precision == "int8" else "fp32"
        cache = encoder_cache_for(embedder.spec, embedder.image_size, request["cache_dir"])
        source = ensure_onnx(cache, embedder.model.visual, embedder.image_size, tower)
        parity = {} if choice.parity is None else {
            f"{choice.backend} {choice.precision}": choice.parity.min_cosine}
        write_bundle(embedder, recognizers, folder, towers={tower: source}, parity=parity)
    prepared = PreparedChoice(
        backend=choice.backend, precision=choice.precision, cpu=choice.cpu,
        fallback_reason=choice.fallback_reason, rejected=choice.rejected,
        warnings=tuple(str(item.message) for item in caught
                       if issubclass(item.category, EncoderFallbackWarning)),
        seconds=round(time.monotonic() - started, 3))
    write_atomically(folder / CHOICE_FILE,
                     lambda stream: stream.write(json.dumps(prepared.to_json(), indent=2)))
    return prepared


def encode_texts(folder: Path, prompts_file: Path, output: Path) -> None:
    """Encode the prompts ``prompts_file`` lists with ``folder``'s model into ``output``."""
    request = _request(folder)
    prompts = json.loads(prompts_file.read_text(encoding="utf-8"))
    embedder = ClipEmbedder(spec_of(request), device="cpu", backend="torch", precision="fp32",
                            threads=request["threads"])
    np.save(output, embedder.embed_texts([str(text) for text in prompts]))


def main(argv: Sequence[str]) -> int:
    """Run one job; 1 with the error in the error file, 2 on a usage error."""
    jobs = {"bundle": 3, "texts": 5}
    if not argv or jobs.get(argv[0]) != len(argv):
        print(__doc__, file=sys.stderr)
        return 2
    error_file = Path(argv[-1])
    try:
        if argv[0] == "bundle":
            prepare_bundle(Path(argv[1]))
        else:
            encode_texts(Path(argv[1]), Path(argv[2]), Path(argv[3]))
    except ClipStateError as error:
        error_file.write_text(str(error) + "\n", encoding="utf-8")
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
