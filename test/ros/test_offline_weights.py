"""An offline robot: the ViT-B-32/openai recognizers load on the same weights given as a file.

No real CLIP weights can be downloaded here, so random ViT-B-32 weights stand in for
openai's: what is checked is that a recognizer made for ``ViT-B-32``/``openai`` is accepted
by a node given ``model_checkpoint`` (with ``model_pretrained`` at its default, ``openai``),
which before the weights fingerprint it was not. Slow (ViT-B-32 built twice, about 80 s on
an AVX2-only CPU): ``make test-slow``.
"""

from __future__ import annotations

import re

import pytest

pytestmark = pytest.mark.slow


def test_vit_b32_openai_recognizers_load_on_a_local_copy_of_the_weights(
        start_node, ros_install, ros_helper, tmp_path):
    import open_clip
    import torch
    from safetensors.torch import save_file

    torch.manual_seed(0)
    model = open_clip.create_model("ViT-B-32", pretrained=None)
    weights = tmp_path / "ViT-B-32-openai.safetensors"
    save_file({key: value.contiguous() for key, value in model.state_dict().items()}, weights)
    del model
    shipped = ros_install.share / "recognizers" / "vit_b32"
    node = start_node(["-p", f"model_checkpoint:={weights}", "-p", f"recognizers:=['{shipped}']",
                       "-p", "device:=cpu", "-p", "backend:=torch"])
    started = re.compile(r"model ViT-B-32/openai on cpu \(backend torch fp32, \d+ thread\(s\)\); "
                         r"11 recognizer\(s\)")
    ros_helper.wait_for(lambda: started.search(node.output()) or not node.alive(), 180,
                        what="the node to load ViT-B-32 from the file and the 11 recognizers")
    output = node.output()
    assert node.alive(), output
    assert "was made for model" not in output and "door_open" in output
    assert "Traceback" not in output
