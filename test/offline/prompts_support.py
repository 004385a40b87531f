"""Test helper: write a prompt file back as a prompt-spec document (round-trip checks)."""

from __future__ import annotations

from typing import Any

import yaml

from clip_state_recognition.offline.prompts import SPEC_VERSION, PromptFile


def dump_prompt_spec(prompt_file: PromptFile) -> str:
    """A prompt-spec document for ``prompt_file`` (its spec, or its listed prompts)."""
    document: dict[str, Any] = {"version": SPEC_VERSION, "name": prompt_file.name,
                                "description": prompt_file.description}
    if prompt_file.spec is None:
        document["prompts"] = [{"text": text, "polarity": sign}
                               for text, sign in prompt_file.prompts]
    else:
        spec = prompt_file.spec
        document.update(
            subject=spec.subject, true_state=spec.true_state, false_state=spec.false_state,
            template=spec.template, indefinite=spec.indefinite, articles=list(spec.articles),
            state_expressions=[list(pair) for pair in spec.state_expressions],
            wordings=list(spec.wordings), modifiers=list(spec.modifiers))
    return yaml.safe_dump(document, sort_keys=False, allow_unicode=True, width=99)
