"""Numeric precision of training and inference: bf16 where the CPU computes it natively.

``trainer.precision`` takes Lightning's values (``32-true``, ``bf16-mixed``, ...). On a CPU
without native bfloat16 arithmetic (AVX-512 BF16 or AMX), bf16 autocast is emulated and
slower than fp32, so :func:`resolve_precision` falls back to ``32-true`` there, with a
warning. On this project's reference CPU (AMX and AVX-512 BF16) a training step of the
double prong runs about 1.7 times (demo size) to 2.5 times (paper size) faster in bf16;
``benchmarks/predictor.py`` prints fp32 and bf16 side by side.
"""

from __future__ import annotations

import functools
import logging
from pathlib import Path

log = logging.getLogger(__name__)

BF16_CPU_FLAGS = ("avx512_bf16", "amx_bf16")

# Evaluation and mask generation run in 32 bits whatever ``trainer.precision`` trains in, so
# that reported metrics (and the 0.85 / 0.20 thresholds of the Image Similarity) do not
# depend on the training precision; latency is timed in 32 bits too.
EVALUATION_PRECISION = "32-true"


@functools.lru_cache(maxsize=1)
def cpu_supports_bf16() -> bool:
    """True when the CPU has native bfloat16 arithmetic: a ``BF16_CPU_FLAGS`` flag in
    ``/proc/cpuinfo`` (x86 Linux; oneDNN's own check would also accept plain AVX-512 CPUs,
    where bf16 is emulated and slower), else, where there is no ``/proc/cpuinfo`` or it names
    no x86 flags (e.g. aarch64), oneDNN's check."""
    try:
        flags = Path("/proc/cpuinfo").read_text().split()
        if "avx2" in flags or "sse4_2" in flags:  # an x86 CPU: its flags decide
            return any(flag in flags for flag in BF16_CPU_FLAGS)
    except OSError:
        pass
    try:
        import torch

        return bool(torch.ops.mkldnn._is_mkldnn_bf16_supported())
    except (AttributeError, RuntimeError):
        return False


def resolve_precision(precision: str, accelerator: str = "cpu") -> str:
    """The precision to run: ``precision``, except on a CPU a float16 one, which becomes
    ``"bf16-mixed"`` (as Lightning would run it), and a bf16 one without native bf16, which
    becomes ``"32-true"`` (both logged)."""
    precision = str(precision)
    on_cpu = accelerator == "cpu"
    if accelerator == "auto":
        import torch

        on_cpu = not torch.cuda.is_available()
    if on_cpu and precision.startswith("16"):  # Lightning would run it as bf16 on a CPU
        log.warning("precision %s on a CPU: %s instead", precision, "bf16-mixed")
        precision = "bf16-mixed"
    if on_cpu and precision.startswith("bf16") and not cpu_supports_bf16():
        log.warning(
            "trainer.precision=%s: this CPU has no native bf16; training in 32-true", precision
        )
        return "32-true"
    return precision


__all__ = ["BF16_CPU_FLAGS", "EVALUATION_PRECISION", "cpu_supports_bf16", "resolve_precision"]
