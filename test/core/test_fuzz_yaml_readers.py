"""Property-based tests of the YAML and JSON readers: a value or the package's error, fast.

Each reader gets documents of its own format, mutated (``fuzz_support``), and hostile ones
(deep nesting, alias expansion, huge values, binary bytes); the only outcomes allowed are a
valid object or the package's own error, in one short line naming the file, within a few
seconds. The ``make-test`` profile (``test/conftest.py``) bounds the examples.
"""

from __future__ import annotations

import json
from pathlib import Path

from fuzz_support import VALUES, check_reader, mutated_texts, yaml_inputs
from hypothesis import given
from hypothesis import strategies as st

from clip_state_recognition.fixture.demo_patrol import DEMO_LABELS
from clip_state_recognition.bags.labels import GroundTruth, format_labels, load_labels
from clip_state_recognition.core.recognizer_file import Recognizer, load_recognizer
from clip_state_recognition.core.safe_documents import load_json, load_yaml
from clip_state_recognition.errors import DatasetError, DocumentError, RecognizerFileError
from clip_state_recognition.offline.prompts import PromptFile, load_prompt_spec

REPO_ROOT = Path(__file__).resolve().parents[2]
RECOGNIZER = (REPO_ROOT / "recognizers" / "fixture" / "door_open.yaml").read_text()
PROMPT_SPEC = (REPO_ROOT / "recognizers" / "prompt_specs" / "light_on.yaml").read_text()
LABELS = DEMO_LABELS.read_text()


def _write(folder: Path, name: str, text: str) -> Path:
    path = folder / name
    path.write_text(text, encoding="utf-8", errors="surrogatepass")
    return path


@given(text=st.text(max_size=300) | yaml_inputs(RECOGNIZER))
def test_the_shared_yaml_loader_gives_a_value_or_refuses(text: str) -> None:
    check_reader(lambda: load_yaml(text), DocumentError)


@given(document=VALUES, cut=st.integers(min_value=0, max_value=200))
def test_the_shared_json_loader_gives_a_value_or_refuses(document: object, cut: int) -> None:
    text = json.dumps(document, default=str)
    check_reader(lambda: load_json(text), DocumentError)
    check_reader(lambda: load_json(text[:cut] + "[" * 100 + text[cut:]), DocumentError)


@given(text=yaml_inputs(RECOGNIZER))
def test_recognizer_files_load_or_are_refused_in_one_line(tmp_path: Path, text: str) -> None:
    path = _write(tmp_path, "fuzzed.yaml", text)
    result = check_reader(lambda: load_recognizer(path), RecognizerFileError, source=str(path))
    assert result is None or isinstance(result, Recognizer)


@given(data=st.binary(max_size=300))
def test_recognizer_files_of_any_bytes_are_refused_in_one_line(tmp_path: Path,
                                                               data: bytes) -> None:
    path = tmp_path / "bytes.yaml"
    path.write_bytes(data)
    check_reader(lambda: load_recognizer(path), RecognizerFileError, source=str(path))


@given(text=yaml_inputs(PROMPT_SPEC))
def test_prompt_specs_load_or_are_refused_in_one_line(tmp_path: Path, text: str) -> None:
    path = _write(tmp_path, "fuzzed.yaml", text)
    result = check_reader(lambda: load_prompt_spec(path), RecognizerFileError,
                          source=str(path))
    assert result is None or isinstance(result, PromptFile)


@given(text=yaml_inputs(LABELS))
def test_labels_files_load_or_are_refused_in_one_line(tmp_path: Path, text: str) -> None:
    path = _write(tmp_path, "labels.yaml", text)
    result = check_reader(lambda: load_labels(path), DatasetError, source=str(path))
    assert result is None or isinstance(result, GroundTruth)


@given(data=st.data())
def test_json_labels_files_load_or_are_refused_in_one_line(tmp_path: Path,
                                                           data: st.DataObject) -> None:
    good = format_labels(load_labels(DEMO_LABELS),
                         as_json=True)
    text = data.draw(mutated_texts(good) | st.text(max_size=200))
    path = _write(tmp_path, "labels.json", text)
    result = check_reader(lambda: load_labels(path), DatasetError, source=str(path))
    assert result is None or isinstance(result, GroundTruth)
