"""Temporal stability: defaults are the paper's per-frame rule; hysteresis and N frames hold."""

from __future__ import annotations

import math

import pytest

from clip_state_recognition.core.bank import (StabilityConfig, StateFilter, StateFilterBank,
                                                  own_config)


def run(state_filter: StateFilter, margins: list[float]) -> list[bool]:
    return [state_filter.update(margin) for margin in margins]


def test_default_filter_is_exactly_margin_greater_than_zero():
    margins = [0.3, -0.1, 0.0, 1e-9, -1e-9, 0.2, 0.0, -0.5, 0.01]
    assert run(StateFilter(), margins) == [margin > 0 for margin in margins]
    assert StabilityConfig().is_paper_behaviour


def test_hysteresis_ignores_flicker_inside_the_band():
    state_filter = StateFilter(StabilityConfig(hysteresis=0.05))
    states = run(state_filter, [-0.2, 0.02, 0.04, 0.06, -0.03, -0.049, -0.05, 0.03])
    assert states == [False, False, False, True, True, True, False, False]


def test_consecutive_frames_delay_a_change_and_reset_on_disagreement():
    state_filter = StateFilter(StabilityConfig(consecutive_frames=3))
    states = run(state_filter, [-1, 1, 1, -1, 1, 1, 1, -1, -1, -1])
    assert states == [False, False, False, False, False, False, True, True, True, False]


def test_first_frame_is_published_at_once_even_with_stability():
    state_filter = StateFilter(StabilityConfig(hysteresis=0.5, consecutive_frames=10))
    assert state_filter.update(0.01) is True


def test_both_combined_need_n_frames_beyond_the_band():
    state_filter = StateFilter(StabilityConfig(hysteresis=0.1, consecutive_frames=2))
    states = run(state_filter, [-1, 0.05, 0.2, 0.05, 0.2, 0.2])
    assert states == [False, False, False, False, False, True]


def update(bank: StateFilterBank, name: str, margin: float) -> bool | None:
    return bank.update_in_view(name, margin, gate_margin=math.nan, time_s=0.0)[0]


def test_bank_keeps_states_across_reconfiguration_and_forgets_unloaded_names():
    bank = StateFilterBank()
    assert update(bank, "door_open", 0.2) is True
    bank.configure(StabilityConfig(consecutive_frames=2),
                   {"light_on": StabilityConfig(hysteresis=0.3)})
    assert bank.config_for("light_on").hysteresis == 0.3
    assert update(bank, "door_open", -0.2) is True
    assert update(bank, "door_open", -0.2) is False
    assert update(bank, "light_on", -0.1) is False
    assert update(bank, "light_on", 0.2) is False
    bank.keep_only(["light_on"])
    assert update(bank, "door_open", 0.2) is True


@pytest.mark.parametrize("kwargs", [{"hysteresis": -0.1}, {"hysteresis": float("nan")},
                                    {"consecutive_frames": 0}])
def test_invalid_configurations_are_refused(kwargs):
    with pytest.raises(ValueError):
        StabilityConfig(**kwargs)


def test_a_recognizers_own_settings_inherit_the_default_below_range():
    default = StabilityConfig(hysteresis=0.05, consecutive_frames=3)
    assert own_config(default) == default
    assert own_config(default, hysteresis=0.0) == StabilityConfig(0.0, 3)
    assert own_config(default, consecutive_frames=1) == StabilityConfig(0.05, 1)
