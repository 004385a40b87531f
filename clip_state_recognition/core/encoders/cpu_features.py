"""What this CPU runs natively (int8: VNNI; bf16), read once from ``/proc/cpuinfo``."""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

CPUINFO = Path("/proc/cpuinfo")
VNNI_FLAGS = ("avx512_vnni", "avx_vnni")
BF16_FLAGS = ("amx_bf16", "avx512_bf16")


@dataclass(frozen=True)
class CpuFeatures:
    """A CPU's model name (or ``unknown CPU``) and ``/proc/cpuinfo`` flags."""

    model: str
    flags: frozenset[str]

    @property
    def int8_native(self) -> bool:
        return any(flag in self.flags for flag in VNNI_FLAGS)

    @property
    def bf16_native(self) -> bool:
        return any(flag in self.flags for flag in BF16_FLAGS)

    def vector_class(self) -> str:
        """The widest SIMD class: ``AMX``, ``AVX-512 [VNNI]``, ``AVX2 [VNNI]`` or ``older``."""
        if "amx_tile" in self.flags or "amx_bf16" in self.flags:
            return "AMX"
        if "avx512f" in self.flags:
            return "AVX-512 VNNI" if "avx512_vnni" in self.flags else "AVX-512"
        if "avx2" in self.flags:
            return "AVX2 VNNI" if "avx_vnni" in self.flags else "AVX2"
        return "older"

    def describe(self) -> str:
        """``<model> (<vector class>)``, for logs and benchmark tables."""
        return f"{self.model} ({self.vector_class()})"

    def missing_for(self, precision: str) -> str:
        """What this CPU lacks to run ``precision`` natively (``""``: nothing)."""
        if precision == "int8" and not self.int8_native:
            return f"{self.describe()} has no VNNI ({' or '.join(VNNI_FLAGS)})"
        if precision == "bf16" and not self.bf16_native:
            return f"{self.describe()} has no bf16 instructions ({' or '.join(BF16_FLAGS)})"
        return ""


def parse_cpuinfo(text: str) -> CpuFeatures:
    """The first processor's model name and flags from ``/proc/cpuinfo`` text."""
    model, flags = "unknown CPU", frozenset[str]()
    for line in text.splitlines():
        key, _, value = line.partition(":")
        key = key.strip()
        if key == "model name" and model == "unknown CPU":
            model = value.strip() or model
        elif key == "flags" and not flags:
            flags = frozenset(value.split())
        if flags and model != "unknown CPU":
            break
    return CpuFeatures(model, flags)


@lru_cache(maxsize=1)
def cpu_features() -> CpuFeatures:
    """This machine's CPU (read once; ``unknown CPU`` without flags off Linux)."""
    try:
        return parse_cpuinfo(CPUINFO.read_text(encoding="utf-8", errors="replace"))
    except OSError:
        return CpuFeatures("unknown CPU", frozenset())
