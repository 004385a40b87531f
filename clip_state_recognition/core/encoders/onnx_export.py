"""Export the CLIP image tower to ONNX once, and quantise it to int8 weights by the CPU's
:func:`int8_scheme` (8-bit with VNNI, else 7-bit with the end weight layers at fp32)."""

from __future__ import annotations

import functools
import inspect
import logging
import warnings
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

import torch

from clip_state_recognition.core.encoders import INPUT_NAME, OUTPUT_NAME
from clip_state_recognition.core.encoders.cpu_features import CpuFeatures, cpu_features
from clip_state_recognition.core.encoders.encoder_cache import EncoderCache
from clip_state_recognition.core.safe_documents import first_line
from clip_state_recognition.errors import ModelLoadError

ONNX_OPSET = 17


def torchscript_onnx_export(module: torch.nn.Module, example: torch.Tensor, target: Path, *,
                            input_names: Sequence[str], output_names: Sequence[str],
                            dynamic_axes: Mapping[str, Mapping[int, str]],
                            opset_version: int) -> None:
    """``torch.onnx.export`` by TorchScript on torch 2.3 and later, attention's fast path off."""
    takes_dynamo = "dynamo" in inspect.signature(torch.onnx.export).parameters
    export = functools.partial(torch.onnx.export, module, (example,), str(target),
                               input_names=input_names, output_names=output_names,
                               dynamic_axes=dynamic_axes, opset_version=opset_version)
    fastpath = torch.backends.mha.get_fastpath_enabled()
    torch.backends.mha.set_fastpath_enabled(False)
    try:
        if takes_dynamo:
            export(dynamo=False)
        else:
            export()
    finally:
        torch.backends.mha.set_fastpath_enabled(fastpath)


def export_image_tower(visual: torch.nn.Module, image_size: tuple[int, int], target: Path) -> None:
    """Write ``visual`` (fp32) as an ONNX graph ``pixels (B,3,H,W) -> features (B,D)``."""
    example = torch.zeros(1, 3, *image_size, dtype=torch.float32)
    try:
        with warnings.catch_warnings(), torch.inference_mode(False), torch.no_grad():
            warnings.simplefilter("ignore")
            torchscript_onnx_export(visual.eval(), example, target, opset_version=ONNX_OPSET,
                                    input_names=[INPUT_NAME], output_names=[OUTPUT_NAME],
                                    dynamic_axes={INPUT_NAME: {0: "batch"},
                                                  OUTPUT_NAME: {0: "batch"}})
    except Exception as err:  # the exporter raises many kinds
        raise ModelLoadError(f"ONNX export of the image tower to {target} failed "
                             f"({first_line(err)}); use --backend torch") from err


@dataclass(frozen=True)
class Int8Scheme:
    """How the tower's weights are quantised to int8 (``name``: the cache file's variant)."""

    name: str
    reduce_range: bool
    fp32_ends: bool = False

    def describe(self) -> str:
        """``8-bit weights`` or ``7-bit weights, fp32 ends``, for logs."""
        bits = "7-bit weights" if self.reduce_range else "8-bit weights"
        return bits + (", fp32 ends" if self.fp32_ends else "")


def int8_scheme(cpu: CpuFeatures | None = None) -> Int8Scheme:
    """The int8 scheme that holds on ``cpu`` (default: this machine's)."""
    if (cpu or cpu_features()).int8_native:
        return Int8Scheme("int8", reduce_range=False)
    return Int8Scheme("int8_7bit_inner", reduce_range=True, fp32_ends=True)


WEIGHT_OPS = ("Conv", "MatMul", "Gemm")


def end_weight_layers(model_path: Path) -> list[str]:
    """The names of the first and the last :data:`WEIGHT_OPS` node with a stored weight."""
    import onnx

    graph = onnx.load(str(model_path), load_external_data=False).graph
    stored = {initializer.name for initializer in graph.initializer}
    layers = [node.name for node in graph.node
              if node.op_type in WEIGHT_OPS and any(name in stored for name in node.input)]
    return sorted({layers[0], layers[-1]}) if layers else []


def quantize_int8(source: Path, target: Path, scheme: Int8Scheme | None = None) -> None:
    """Dynamic int8 quantisation of the fp32 tower ``source`` (default: this CPU's scheme)."""
    try:
        from onnxruntime.quantization import QuantType, quantize_dynamic
    except ImportError as err:
        raise ModelLoadError("int8 export needs onnxruntime (pip install -r "
                             "requirements.txt); or use --precision fp32") from err
    root_logger = logging.getLogger()
    previous = root_logger.level
    root_logger.setLevel(logging.ERROR)  # the quantiser logs a pre-processing hint per call
    try:
        scheme = scheme or int8_scheme()
        quantize_dynamic(str(source), str(target), weight_type=QuantType.QInt8, per_channel=True,
                         reduce_range=scheme.reduce_range,
                         nodes_to_exclude=end_weight_layers(source) if scheme.fp32_ends else [])
    except Exception as err:  # the quantiser raises many kinds
        raise ModelLoadError(f"int8 quantisation of {source} failed ({first_line(err)}); "
                             f"use --precision fp32") from err
    finally:
        root_logger.setLevel(previous)


def ensure_onnx(cache: EncoderCache, visual: torch.nn.Module, image_size: tuple[int, int],
                precision: str) -> Path:
    """The cached ONNX tower at ``fp32`` or ``int8`` (this CPU's scheme), exported if missing."""
    if precision not in ("fp32", "int8"):
        raise ModelLoadError(f"no ONNX export at precision '{precision}' (fp32 or int8)")
    fp32 = cache.onnx_path("fp32")
    if not fp32.is_file():
        with cache.exporting(fp32, "onnx_fp32", torch=torch.__version__) as staged:
            export_image_tower(visual, image_size, staged)
    if precision == "fp32":
        return fp32
    scheme = int8_scheme()
    int8 = cache.onnx_path(scheme.name)
    if not int8.is_file():
        with cache.exporting(int8, f"onnx_{scheme.name}") as staged:
            quantize_int8(fp32, staged, scheme)
    return int8
