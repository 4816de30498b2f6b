"""Whether this CPU computes bf16 natively: the default of ``train.bf16``.

bf16 autocast pays only where the CPU has bf16 matrix instructions -- AMX (Intel Sapphire Rapids
and later) or AVX512-BF16 (Cooper Lake, AMD Zen 4 and later); oneDNN then runs the trunk's
convolutions in bf16 (1.8x fp32's samples/s on the AMX machine of docs/training.md). Without
them torch falls back to a scalar bf16 path: on a 2-core AVX2-only AMD EPYC, a fine-tune's first
update ran at 58 samples/s in bf16 against 682 in fp32 (2026-12-22). So bf16 is the default only
where it is native.
"""

from __future__ import annotations

import functools

_NATIVE_FLAGS = ("amx_bf16", "avx512_bf16")


def cpu_flags(cpuinfo: str) -> frozenset[str]:
    """The feature flags of the first processor in ``/proc/cpuinfo`` text (empty if none)."""
    for line in cpuinfo.splitlines():
        key, _, value = line.partition(":")
        if key.strip() == "flags":
            return frozenset(value.split())
    return frozenset()


@functools.lru_cache(maxsize=1)
def native_bf16() -> bool:
    """True when the CPU has AMX-BF16 or AVX512-BF16 (Linux ``/proc/cpuinfo``; False elsewhere
    or when it cannot be read: fp32 is never slow)."""
    try:
        with open("/proc/cpuinfo", encoding="utf-8", errors="replace") as fh:
            flags = cpu_flags(fh.read())
    except OSError:
        return False
    return any(f in flags for f in _NATIVE_FLAGS)
