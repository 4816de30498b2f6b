"""train.bf16's default follows the CPU: bf16 only where it is native (escort_agent.precision)."""

from __future__ import annotations

import pytest

from escort_agent import precision
from escort_agent.train_config import TrainConfig

AVX2_ONLY = "processor\t: 0\nvendor_id\t: AuthenticAMD\nflags\t\t: fpu sse2 avx avx2 fma\n\nprocessor\t: 1\n"
AMX = "processor\t: 0\nflags\t\t: fpu avx2 avx512f avx512_bf16 amx_bf16 amx_tile\n"


def test_cpu_flags_reads_the_first_processor() -> None:
    assert precision.cpu_flags(AVX2_ONLY) == {"fpu", "sse2", "avx", "avx2", "fma"}
    assert "amx_bf16" in precision.cpu_flags(AMX)
    assert precision.cpu_flags("no flags here") == frozenset()


@pytest.mark.parametrize("text, native", [(AVX2_ONLY, False), (AMX, True),
                                           ("flags : avx512f avx512_bf16\n", True), ("", False)])
def test_native_bf16_and_the_default(monkeypatch, tmp_path, text: str, native: bool) -> None:
    info = tmp_path / "cpuinfo"
    info.write_text(text)
    real_open = open
    monkeypatch.setattr("builtins.open", lambda p, *a, **k: real_open(info if p == "/proc/cpuinfo" else p, *a, **k))
    precision.native_bf16.cache_clear()
    try:
        assert precision.native_bf16() is native
        assert TrainConfig().bf16 is native
        assert TrainConfig(bf16=True).bf16 is True and TrainConfig(bf16=False).bf16 is False
    finally:
        precision.native_bf16.cache_clear()


def test_an_unreadable_cpuinfo_means_fp32(monkeypatch) -> None:
    def refuse(*a, **k):
        raise OSError("no /proc here")

    monkeypatch.setattr("builtins.open", refuse)
    precision.native_bf16.cache_clear()
    try:
        assert precision.native_bf16() is False
    finally:
        monkeypatch.undo()
        precision.native_bf16.cache_clear()
