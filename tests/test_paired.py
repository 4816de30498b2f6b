"""Paired comparison of two evaluations (escort_sim.paired, escort-compare)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from escort_agent.paper.stats import diff_ci
from escort_sim import compare_cli, eval_cli
from escort_sim.paired import compare, mcnemar_exact, paired_diff_ci


def test_mcnemar_exact_by_hand() -> None:
    assert mcnemar_exact(0, 0) == 1.0
    assert mcnemar_exact(5, 0) == pytest.approx(2 / 32)
    assert mcnemar_exact(0, 5) == pytest.approx(2 / 32)
    assert mcnemar_exact(10, 2) == pytest.approx(2 * (1 + 12 + 66) / 4096)
    assert mcnemar_exact(3, 3) == 1.0  # 2 * 42/64 capped
    with pytest.raises(ValueError):
        mcnemar_exact(-1, 2)
    # thousands of discordant episodes (2,000-episode runs of very different controllers)
    assert mcnemar_exact(1500, 300) < 1e-100
    assert mcnemar_exact(900, 900) == 1.0
    assert mcnemar_exact(1100, 1000) == pytest.approx(0.0312, abs=0.002)  # normal approx. 2*(1-Phi(2.16))


def test_uncorrelated_cells_give_the_unpaired_newcombe_interval() -> None:
    a, b, c, d = 4, 2, 6, 3  # a*d == b*c: phi = 0
    got = paired_diff_ci(a, b, c, d)
    n = a + b + c + d
    assert got == pytest.approx(diff_ci(a + b, n, a + c, n))


def test_positive_correlation_narrows_the_interval() -> None:
    # 200 episodes, 146 vs 159 successes, mostly the same episodes
    d, lo, hi = paired_diff_ci(140, 19, 6, 35)
    _, ulo, uhi = diff_ci(159, 200, 146, 200)
    assert d == pytest.approx(13 / 200)
    assert lo < d < hi and hi - lo < 0.6 * (uhi - ulo)
    assert lo > 0 and ulo < 0  # separated when paired, not when the pairing is ignored


def _paired_sample(gen, n, pa, pb, rho):
    u = gen.random(n)
    v = np.where(gen.random(n) < rho, u, gen.random(n))
    return u < pa, v < pb


@pytest.mark.parametrize("pa, pb, rho", [(0.78, 0.73, 0.8), (0.5, 0.5, 0.0), (0.9, 0.6, 0.5)])
def test_coverage_is_about_95_percent(pa: float, pb: float, rho: float) -> None:
    gen = np.random.default_rng(7)
    hits, reps = 0, 2000
    for _ in range(reps):
        sa, sb = _paired_sample(gen, 200, pa, pb, rho)
        both, oa, ob = int(np.sum(sa & sb)), int(np.sum(sa & ~sb)), int(np.sum(~sa & sb))
        _, lo, hi = paired_diff_ci(both, oa, ob, 200 - both - oa - ob)
        hits += lo <= pa - pb <= hi
    assert 0.93 <= hits / reps <= 0.975, hits / reps


def test_compare_counts_and_breach() -> None:
    sa = [True, True, False, False, True]
    sb = [True, False, True, False, False]
    c = compare(sa, sb, [10, 20, 30, 40, 50], [12, 18, 30, 44, 50])
    assert (c.both, c.only_a, c.only_b, c.neither) == (1, 2, 1, 1)
    assert c.diff == pytest.approx(0.2) and c.p_value == 1.0
    assert c.breach_diff == pytest.approx((-2 + 2 + 0 - 4 + 0) / 5)
    with pytest.raises(ValueError):
        compare([True], [True, False], [1.0], [1.0, 2.0])


def _eval_json(tmp_path, name: str, controller: str, episodes: int = 6, seed: int = 3, extra=()) -> str:
    import contextlib
    import io

    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        rc = eval_cli.main(["--controller", controller, "--escorts", "3", "--obstacles", "20", "--episodes",
                            str(episodes), "--seed", str(seed), "--json", "--no-progress", *extra])
    assert rc == 0
    path = tmp_path / name
    path.write_text(buf.getvalue())
    return str(path)


def test_eval_json_has_per_episode_columns(tmp_path) -> None:
    data = json.loads(open(_eval_json(tmp_path, "s.json", "interceptor")).read())
    pe = data["per_episode"]
    assert pe["episode_id"] == list(range(6))
    assert {k: pe["outcome"].count(k) for k in data["outcomes"]} == data["outcomes"]
    assert np.mean(pe["breach_time"]) == pytest.approx(data["breach_time_mean"], abs=1e-3)
    assert sum(o == "goal" for o in pe["outcome"]) / 6 == pytest.approx(data["success_rate"])


def test_escort_compare_end_to_end(tmp_path, capsys) -> None:
    a = _eval_json(tmp_path, "a.json", "interceptor")
    b = _eval_json(tmp_path, "b.json", "static")
    assert compare_cli.main([a, b, "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    pa = json.loads(open(a).read())
    pb = json.loads(open(b).read())
    assert out["n"] == 6 and out["success_a"] == pytest.approx(pa["success_rate"])
    assert out["success_b"] == pytest.approx(pb["success_rate"])
    assert out["both"] + out["only_a"] + out["only_b"] + out["neither"] == 6
    assert compare_cli.main([a, b]) == 0
    assert "exact McNemar p" in capsys.readouterr().out


def test_a_p_value_below_the_smallest_float_is_not_printed_as_zero() -> None:
    assert mcnemar_exact(9, 1376) == 0.0                     # 2 * sum C(1385, i<=9) / 2**1385 < 1e-308
    c = compare(np.array([1] * 9 + [0] * 1376), np.array([0] * 9 + [1] * 1376), np.zeros(1385), np.zeros(1385))
    text = compare_cli.report(c, "a", "b", 2)
    assert "exact McNemar p < 1e-300" in text and "p = 0" not in text
    c = compare(np.array([1, 0, 1, 1]), np.array([0, 1, 1, 1]), np.zeros(4), np.zeros(4))
    assert "exact McNemar p = 1" in compare_cli.report(c, "a", "b", 2)


def test_escort_compare_refuses_what_is_not_paired(tmp_path, capsys) -> None:
    a = _eval_json(tmp_path, "a.json", "static")
    cases = {
        "seed": _eval_json(tmp_path, "s.json", "static", seed=4),
        "episodes": _eval_json(tmp_path, "e.json", "static", episodes=5),
        "obstacles.count": _eval_json(tmp_path, "o.json", "static", extra=("--set", "obstacles.count=21")),
    }
    for word, other in cases.items():
        assert compare_cli.main([a, other]) == compare_cli.EXIT_BAD_INPUT
        err = capsys.readouterr().err
        assert "not paired" in err and word in err, err
    old = tmp_path / "old.json"
    old.write_text(json.dumps({"success_rate": 0.5, "seed": 3, "config": {}}))
    assert compare_cli.main([a, str(old)]) == 2
    assert "per_episode" in capsys.readouterr().err
    assert compare_cli.main([a, str(tmp_path / "missing.json")]) == 2
    assert "cannot read" in capsys.readouterr().err
    (tmp_path / "list.json").write_text(json.dumps({"seed": 3, "config": {}, "per_episode": [1, 2]}))
    assert compare_cli.main([a, str(tmp_path / "list.json")]) == 2
    assert "JSON objects" in capsys.readouterr().err
    (tmp_path / "bad.json").write_text("{")
    assert compare_cli.main([a, str(tmp_path / "bad.json")]) == 2
    assert "not JSON" in capsys.readouterr().err
