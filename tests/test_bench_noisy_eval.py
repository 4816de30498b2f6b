"""bench/noisy_eval.py: the noise it adds (its own generator, std as given), a short run whose
JSON escort-compare can pair, and exit 2 for bad input."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from bench_scripts import load_bench

MODELS = Path(__file__).resolve().parents[1] / "models"


def _bench():
    return load_bench("noisy_eval")


def test_the_noise_is_the_generators_normal_draws_times_std_added_to_the_action():
    bench = _bench()
    base = np.full((4, 3, 2), 0.5, np.float32)
    ctrl = bench.NoisyController(lambda obs, env: base, 0.3, np.random.default_rng(7))
    out = ctrl(None, None)
    expect = base + np.random.default_rng(7).normal(0.0, 0.3, base.shape).astype(np.float32)
    np.testing.assert_array_equal(out, expect)
    assert out.dtype == np.float32
    zero = bench.NoisyController(lambda obs, env: base, 0.0, np.random.default_rng(7))
    np.testing.assert_array_equal(zero(None, None), base)
    big = bench.NoisyController(lambda obs, env: np.zeros((2000, 1, 2), np.float32), 0.3, np.random.default_rng(1))
    assert big(None, None).std() == pytest.approx(0.3, rel=0.05)
    with pytest.raises(ValueError, match="noise std"):
        bench.NoisyController(lambda obs, env: base, float("nan"), np.random.default_rng(0))


def test_a_short_run_is_reproducible_and_its_json_has_escort_evals_layout(tmp_path, capsys):
    bench = _bench()
    outs = []
    for name in ("a", "b"):
        out = tmp_path / f"{name}.json"
        assert bench.main([str(MODELS / "escorts3_obs50.pt"), "--episodes", "3", "--seed", "1",
                           "--obstacles", "10", "--json", str(out)]) == 0
        outs.append(json.loads(out.read_text()))
    a, b = outs
    assert a["per_episode"] == b["per_episode"] and a["episodes"] == 3
    assert a["action_noise_std"] == pytest.approx(np.exp(-1.2))
    assert set(a["per_episode"]) >= {"episode_id", "outcome", "breach_time", "return"}
    assert "+ N(0, 0.301^2) m/s" in capsys.readouterr().out


@pytest.mark.parametrize("args, needle", [
    (["--log-std", "nan"], "--log-std must be finite"),
    (["--log-std", "3"], "--log-std must be finite and <= 2"),
    (["--episodes", "0"], "--episodes must be >= 1"),
    (["--set", "obstacles.nope=1"], "unknown config key"),
])
def test_bad_input_exits_2(args, needle, capsys):
    rc = _bench().main([str(MODELS / "escorts3_obs50.pt")] + args)
    assert rc == 2 and needle in capsys.readouterr().err
