"""View gates from the command line: ``embed --bag --gates``, ``optimize --gate``, ``evaluate
--bag`` on the demo bag with the tiny random model (the plumbing; the fixture model's numbers
are the demo's)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import torch

from clip_state_recognition.demo.files import DEFAULT_BAG, DEFAULT_LABELS, PROMPT_SPECS
from clip_state_recognition.cli.main import main
from clip_state_recognition.core.recognizer_file import load_recognizer
from clip_state_recognition.offline.similarity_file import load_similarities
from cli_support import TINY_MODEL_OPTIONS

torch.set_num_threads(1)
BAG = ["--bag", str(DEFAULT_BAG), "--labels", str(DEFAULT_LABELS)]


@pytest.fixture(scope="module")
def fitted(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("gates")
    assert main(["embed", *BAG, "--prompts", str(PROMPT_SPECS), "--state", "door_open",
                 "--split", "lap", "--gates", "--out", str(root / "sims"),
                 *TINY_MODEL_OPTIONS]) == 0
    assert main(["optimize", str(root / "sims" / "door_open.npz"), "--gate",
                 str(root / "sims" / "door_open_gate.npz"), "--methods", "FISHER",
                 "--cv-repeats", "0", "--out", str(root / "door_open")]) == 0
    return root


def test_embed_gates_writes_in_view_against_out_of_view_frames_of_the_same_laps(fitted: Path
                                                                                ) -> None:
    gate = load_similarities(fitted / "sims" / "door_open_gate.npz")
    state = load_similarities(fitted / "sims" / "door_open.npz")
    assert gate.task == "door_open_gate" and set(gate.y_opt.tolist()) == {1, -1}
    assert gate.prompts == state.prompts and set(gate.polarity.tolist()) == {1}
    assert gate.ids_opt is not None and state.ids_opt is not None
    # the gate's positives are in-view frames of lap 1, like the state's frames
    assert all(identifier < "t0035" for identifier in gate.ids_opt)


def test_optimize_gate_stores_the_gate_in_the_recognizer_with_its_own_report(fitted: Path
                                                                             ) -> None:
    recognizer = load_recognizer(fitted / "door_open" / "door_open.yaml")
    assert recognizer.version == 2 and recognizer.gate is not None
    assert recognizer.gate.fitted and recognizer.gate.provenance.method == "FISHER"
    assert recognizer.gate.provenance.n_opt == 40
    assert (fitted / "door_open" / "gate" / "report.md").is_file()
    assert load_recognizer(fitted / "door_open" / "gate" / "door_open_gate.yaml").gate is None


def test_evaluate_bag_scores_the_gate_and_the_changes_in_and_out_of_view(
        fitted: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = fitted / "evaluation.json"
    capsys.readouterr()
    main(["evaluate", *BAG, "--recognizers", str(fitted / "door_open"), "--json", str(out),
          *TINY_MODEL_OPTIONS])
    printed = capsys.readouterr().out
    assert "changes in view" in printed and "frames to right" in printed
    view = json.loads(out.read_text())["per_state"]["door_open"]["view"]
    assert view["gate"] is not None and 0.0 <= view["gate"]["accuracy"] <= 1.0
    assert {"changes_in_view", "changes_out_of_view", "frames_to_right"} <= set(view)


def test_gates_without_a_bag_are_refused_in_one_line(tmp_path: Path,
                                                     capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["embed", str(tmp_path), "--prompts", str(PROMPT_SPECS), "--gates",
                 "--out", str(tmp_path / "x.npz"), *TINY_MODEL_OPTIONS]) == 2
    assert "--gates needs --bag" in capsys.readouterr().err
