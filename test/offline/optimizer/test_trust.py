"""How far to trust a recognizer: CV estimate, class margin, warnings a user can act on."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from clip_state_recognition.core import method
from clip_state_recognition.fixture import synthetic
from clip_state_recognition.offline.optimizer import generalize, trust


def fisher_prior(a, y, seed):
    fitted = generalize.fit_fisher_prior(a, y, np.ones(a.shape[1]), seed=seed)
    return fitted.weights, fitted.threshold


def assessed(a, labels, *, fit=fisher_prior):
    weights, threshold = fisher_prior(np.asarray(a, float), np.asarray(labels), 0)
    return trust.assess(a, labels, weights, threshold, method_name="FISHER-P", fit=fit,
                        repeats=2)


def well_separated(per_state: int = 10, *, gap: float = 1.0) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(0)
    labels = np.array([1] * per_state + [-1] * per_state)
    a = 0.25 + 0.002 * rng.normal(size=(2 * per_state, 4))
    a[:, 0] += gap * 0.01 * labels
    return a, labels


def test_clean_data_give_a_high_estimate_and_no_warning():
    report = assessed(*well_separated())
    assert report.r_opt == 1.0
    assert report.cv_accuracy == 1.0 and report.cv_folds == 5 and report.cv_repeats == 2
    assert report.cv_low > 0.8 and report.cv_high == 1.0
    assert report.gap > 0 and report.relative_gap > trust.HAIR_RELATIVE_GAP
    assert report.warnings == ()


def test_too_few_and_unbalanced_images_are_warned_about():
    a, labels = well_separated()
    keep = np.r_[0:10, 10:13]
    report = assessed(a[keep], labels[keep])
    text = " ".join(report.warnings)
    assert "too few images: only 3 of state false" in text
    assert "unbalanced: 10 true vs 3 false" in text
    assert report.cv_folds == 3


def test_overlapping_classes_are_reported_as_not_separable():
    rng = np.random.default_rng(1)
    labels = np.array([1, -1] * 10)
    report = assessed(0.25 + 0.01 * rng.normal(size=(20, 3)), labels)
    assert report.gap < 0
    assert any(warning.startswith("not separable") for warning in report.warnings)


def test_a_knife_edge_recognizer_is_separable_only_by_a_hair():
    labels = np.array([1] * 10 + [-1] * 10)
    e = np.r_[np.linspace(1.0, 0.501, 10), np.linspace(0.5, 0.0, 10)]
    margin, gap, relative = trust.class_margin(e, labels, 0.5005)
    assert gap == pytest.approx(0.001) and margin == pytest.approx(0.0005)
    assert relative < trust.HAIR_RELATIVE_GAP
    report = trust.TrustReport(method="X", n_true=10, n_false=10, r_opt=1.0, cv_accuracy=None,
                               cv_low=None, cv_high=None, cv_folds=0, cv_repeats=0,
                               margin=margin, gap=gap, relative_gap=relative, warnings=())
    assert any("by a hair" in warning for warning in trust.trust_warnings(report))


def test_prompts_that_carry_no_signal_get_a_chance_level_estimate_and_warnings():
    task = synthetic.make_task(replace(synthetic.family("noisy"), signal=0.0), 0, n_prompts=64)

    def memorise(a, y, seed):
        fitted = generalize.fit_fast(a, y, np.ones(a.shape[1]), seed=seed, kind="E2")
        return fitted.weights, fitted.threshold

    weights, threshold = memorise(task.a_opt, task.y_opt, 0)
    report = trust.assess(task.a_opt, task.y_opt, weights, threshold, method_name="FAST-2",
                          fit=memorise, repeats=1)
    assert report.r_opt >= 0.85
    assert report.cv_accuracy < 0.75
    assert any(warning.startswith("over-fitted") for warning in report.warnings)
    assert any(warning.startswith("unreliable") for warning in report.warnings)


def test_the_cross_validated_estimate_tracks_accuracy_on_unseen_images():
    errors = []
    for seed in range(6):
        task = synthetic.make_task("mixed", seed)
        polarity = task.polarity

        def fit(a, y, fit_seed, polarity=polarity):
            fitted = generalize.fit_fisher_prior(a, y, polarity, seed=fit_seed)
            return fitted.weights, fitted.threshold

        weights, threshold = fit(task.a_opt, task.y_opt, 0)
        report = trust.assess(task.a_opt, task.y_opt, weights, threshold,
                              method_name="FISHER-P", fit=fit, repeats=2)
        unseen = method.accuracy(method.scores(task.a_eval, weights), task.y_eval, threshold)
        errors.append(report.cv_accuracy - unseen)
    assert abs(np.mean(errors)) < 0.1


def test_without_a_fit_only_margins_are_reported_and_the_report_is_json_ready():
    import json

    a, labels = well_separated()
    weights, threshold = fisher_prior(a, labels, 0)
    report = trust.assess(a, labels, weights, threshold, method_name="ALL", fit=None)
    assert report.cv_accuracy is None and report.cv_folds == 0
    document = json.loads(json.dumps(report.as_dict(), allow_nan=False))
    assert document["method"] == "ALL" and document["R_opt"] == 100.0
    assert any("R_opt 100 %" in line for line in trust.summary_lines(report))


def test_wilson_interval_brackets_the_share():
    low, high = trust.wilson_interval(18, 20)
    assert low < 0.9 < high and 0.6 < low and high < 1.0
    assert trust.wilson_interval(0, 0) == (0.0, 1.0)
    assert math.isclose(trust.wilson_interval(20, 20)[1], 1.0)


def test_optimize_tells_the_user_how_far_to_trust_the_default_recognizer(tmp_path, capsys):
    import dataclasses
    import json

    from clip_state_recognition.cli.main import main
    from clip_state_recognition.core.recognizer_file import load_recognizer
    from clip_state_recognition.offline.similarity_file import save_similarities

    task = synthetic.make_task("mixed", 3)
    keep = np.r_[np.flatnonzero(task.y_opt == 1)[:9], np.flatnonzero(task.y_opt == -1)[:5]]
    few = dataclasses.replace(task, a_opt=task.a_opt[keep], y_opt=task.y_opt[keep],
                              ids_opt=None)
    sims = save_similarities(few, tmp_path / "few.npz")
    out = tmp_path / "fitted"
    assert main(["optimize", str(sims), "--methods", "FISHER-P,ALL", "--model", "ViT-B-32",
                 "--out", str(out), "--no-progress"]) == 0
    printed = capsys.readouterr().out
    assert "unseen-image accuracy (cross-validated, 5-fold x 3)" in printed
    assert "warning: too few images: only 5 of state false" in printed
    document = json.loads((out / "report.json").read_text())
    assert document["default"] == "FISHER-P" and document["trust"]["method"] == "FISHER-P"
    assert 0.0 <= document["trust"]["R_cv_low"] <= document["trust"]["R_cv"] <= 100.0
    assert any("too few images" in warning for warning in document["trust"]["warnings"])
    recognizer = load_recognizer(out / f"{task.task}.yaml")
    assert recognizer.provenance.method == "FISHER-P"
    assert recognizer.provenance.cv_accuracy == pytest.approx(document["trust"]["R_cv"] / 100)
    assert "How far to trust FISHER-P" in (out / "report.md").read_text()
