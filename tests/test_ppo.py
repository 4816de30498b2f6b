"""escort_agent.ppo: GAE episode boundaries and masks, the PPO loss, running statistics."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from escort_agent.ppo import (RunningNorm, compute_gae, episode_flags, explained_variance, masked_mean,
                              next_values_from, normalize_advantages, ppo_loss)

torch.set_num_threads(1)

G, L = 0.9, 0.8  # gamma, lambda; gamma * lambda = 0.72


def col(*x):
    """A (T, 1) float32 column."""
    return np.asarray(x, np.float32)[:, None]


def test_three_step_episode_with_termination():
    r, v = col(1, 2, 3), col(0.5, 1.0, 1.5)
    nv = col(1.0, 1.5, 99.0)  # 99 must be ignored: the last step terminates
    d, tr = col(0, 0, 1), col(0, 0, 0)
    adv, ret = compute_gae(r, v, nv, d, tr, G, L)
    # delta2 = 3 - 1.5 = 1.5; delta1 = 2 + .9*1.5 - 1 = 2.35; delta0 = 1 + .9*1 - .5 = 1.4
    # A2 = 1.5; A1 = 2.35 + .72*1.5 = 3.43; A0 = 1.4 + .72*3.43 = 3.8696
    np.testing.assert_allclose(adv[:, 0], [3.8696, 3.43, 1.5], rtol=1e-6)
    np.testing.assert_allclose(ret[:, 0], [4.3696, 4.43, 3.0], rtol=1e-6)
    # lambda = 1: returns are the discounted Monte-Carlo returns 5.23, 4.7, 3
    _, ret1 = compute_gae(r, v, nv, d, tr, G, 1.0)
    np.testing.assert_allclose(ret1[:, 0], [5.23, 4.7, 3.0], rtol=1e-6)


def test_truncation_bootstraps_from_final_value():
    r, v = col(1, 1), col(2, 3)
    nv = col(3, 10)  # V(final obs) = 10 at the truncated last step
    adv, ret = compute_gae(r, v, nv, col(0, 0), col(0, 1), G, L)
    # delta1 = 1 + .9*10 - 3 = 7; delta0 = 1 + .9*3 - 2 = 1.7; A0 = 1.7 + .72*7 = 6.74
    np.testing.assert_allclose(adv[:, 0], [6.74, 7.0], rtol=1e-6)
    np.testing.assert_allclose(ret[:, 0], [8.74, 10.0], rtol=1e-6)
    # the same step as a termination does not bootstrap: delta1 = 1 - 3 = -2
    adv_t, _ = compute_gae(r, v, nv, col(0, 1), col(0, 0), G, L)
    np.testing.assert_allclose(adv_t[:, 0], [1.7 - 0.72 * 2, -2.0], rtol=1e-6)


def test_two_episodes_back_to_back_in_one_row():
    r, v = col(1, 1, 1, 1), col(1, 2, 3, 4)
    nv = col(2, 99, 4, 5)  # episode A: steps 0-1 (terminates); B: 2-3, bootstrap 5 at the rollout end
    adv, _ = compute_gae(r, v, nv, col(0, 1, 0, 0), col(0, 0, 0, 0), G, L)
    # A3 = 1 + 4.5 - 4 = 1.5; A2 = 1 + 3.6 - 3 + .72*1.5 = 2.68; A1 = 1 - 2 = -1 (no carry);
    # A0 = 1 + 1.8 - 1 + .72*(-1) = 1.08
    np.testing.assert_allclose(adv[:, 0], [1.08, -1.0, 2.68, 1.5], rtol=1e-6)
    # each episode computed on its own gives the same numbers
    a_ep, _ = compute_gae(r[:2], v[:2], nv[:2], col(0, 1), col(0, 0), G, L)
    b_ep, _ = compute_gae(r[2:], v[2:], nv[2:], col(0, 0), col(0, 0), G, L)
    np.testing.assert_allclose(adv, np.concatenate([a_ep, b_ep]), rtol=1e-6)
    # a truncation boundary (time limit) with V(final) = 7 != values[2]: bootstrap, no carry
    nv_t = col(2, 7, 4, 5)
    adv_t, _ = compute_gae(r, v, nv_t, col(0, 0, 0, 0), col(0, 1, 0, 0), G, L)
    # A1 = 1 + .9*7 - 2 = 5.3; A0 = 1.8 + .72*5.3 = 5.616
    np.testing.assert_allclose(adv_t[:, 0], [5.616, 5.3, 2.68, 1.5], rtol=1e-6)


def test_masked_entries_and_escort_leaving():
    nan = np.nan
    # row 0: a plain 4-step stretch; row 1: escort leaves after step 1 (truncation, bootstrap
    # from values[1] as no final obs exists), slot empty at step 2 (garbage), new escort at step 3.
    r = np.array([[1, 1], [1, 1], [1, nan], [1, 2]], np.float32)
    v = np.array([[0, 1], [0, 2], [0, nan], [0, 1]], np.float32)
    nv = np.array([[0, 2], [0, 2], [0, nan], [0, 3]], np.float32)
    d = np.zeros((4, 2), bool)
    tr = np.zeros((4, 2), bool)
    tr[1, 1] = True
    valid = np.array([[1, 1], [1, 1], [1, 0], [1, 1]], bool)
    adv, ret = compute_gae(r, v, nv, d, tr, G, L, valid=valid)
    # row 1: A3 = 2 + 2.7 - 1 = 3.7; A2 = 0; A1 = 1 + 1.8 - 2 = 0.8; A0 = 1.8 + .72*.8 = 2.376
    np.testing.assert_allclose(adv[:, 1], [2.376, 0.8, 0.0, 3.7], rtol=1e-6)
    np.testing.assert_allclose(ret[:, 1], [3.376, 2.8, 0.0, 4.7], rtol=1e-6)
    assert np.all(np.isfinite(adv)) and np.all(np.isfinite(ret))
    # row 0: constant reward 1, zero values: A3 = 1, A2 = 1 + .72, ...
    exp0, a = [], 0.0
    for _ in range(4):
        a = 1 + 0.72 * a
        exp0.insert(0, a)
    np.testing.assert_allclose(adv[:, 0], exp0, rtol=1e-6)
    # the invalid step alone cuts the recursion: without the truncs flag the result is the same
    adv2, _ = compute_gae(r, v, nv, d, np.zeros_like(tr), G, L, valid=valid)
    np.testing.assert_allclose(adv2, adv, rtol=1e-6)
    # torch in, torch out, same numbers
    adv_t, ret_t = compute_gae(*(torch.from_numpy(x) for x in (r, v, nv, d, tr)), G, L,
                               valid=torch.from_numpy(valid))
    assert isinstance(adv_t, torch.Tensor)
    np.testing.assert_allclose(adv_t.numpy(), adv, rtol=1e-6)
    np.testing.assert_allclose(ret_t.numpy(), ret, rtol=1e-6)


def test_gae_rejects_bad_shapes():
    with pytest.raises(ValueError, match="values"):
        compute_gae(np.zeros((3, 2)), np.zeros((3, 1)), np.zeros((3, 2)), np.zeros((3, 2)),
                    np.zeros((3, 2)), G, L)


def test_next_values_from():
    v = np.array([[1, 2], [3, 4], [5, 6]], np.float32)
    nv = next_values_from(v, np.array([7, 8], np.float32))
    np.testing.assert_array_equal(nv, [[3, 4], [5, 6], [7, 8]])
    m = np.zeros((3, 2), bool)
    m[0, 1] = True
    np.testing.assert_array_equal(next_values_from(v, [7, 8], m), [[3, 2], [5, 6], [7, 8]])
    bv = np.full((3, 2), 9, np.float32)
    np.testing.assert_array_equal(next_values_from(v, [7, 8], m, bv), [[3, 9], [5, 6], [7, 8]])
    nvt = next_values_from(torch.from_numpy(v), torch.tensor([7.0, 8.0]), torch.from_numpy(m))
    np.testing.assert_array_equal(nvt.numpy(), [[3, 2], [5, 6], [7, 8]])


def test_episode_flags():
    # env 0: running, escort 1 leaves, slot 2 empty; env 1: terminated; env 2: truncated; env 3 idle
    active = np.array([[1, 1, 0], [1, 1, 0], [1, 0, 0], [1, 0, 0]], bool)
    nxt = np.array([[1, 0, 1], [1, 1, 1], [1, 1, 0], [1, 0, 0]], bool)  # env 0 slot 2 joins
    term = np.array([0, 1, 0, 0], bool)
    trunc = np.array([0, 0, 1, 0], bool)
    idle = np.array([0, 0, 0, 1], bool)
    valid, dones, truncs = episode_flags(active, nxt, term, trunc, term | trunc, idle)
    np.testing.assert_array_equal(valid, [[1, 1, 0], [1, 1, 0], [1, 0, 0], [0, 0, 0]])
    np.testing.assert_array_equal(dones, [[0, 0, 0], [1, 1, 0], [0, 0, 0], [0, 0, 0]])
    np.testing.assert_array_equal(truncs, [[0, 1, 0], [0, 0, 0], [1, 0, 0], [0, 0, 0]])


# --------------------------------------------------------------------------- loss

def _loss(ratio, adv, **kw):
    ratio = torch.as_tensor(ratio, dtype=torch.float32)
    new_logp = torch.log(ratio).requires_grad_(True)
    z = torch.zeros_like(ratio)
    kw.setdefault("norm_adv", False)
    kw.setdefault("vf_coef", 0.0)
    loss, stats = ppo_loss(new_logp, z, torch.as_tensor(adv, dtype=torch.float32), z, z, z, z,
                           clip_coef=0.2, ent_coef=0.0, clip_vloss=False, **kw)
    return loss, stats, new_logp


@pytest.mark.parametrize("ratio, adv, expected, grad", [
    (1.5, +1.0, -1.2, 0.0),   # above 1+eps, A>0: clipped at 1.2, no gradient
    (1.5, -1.0, +1.5, 1.5),   # above 1+eps, A<0: unclipped (pessimistic), gradient -A*r = 1.5
    (0.5, +1.0, -0.5, -0.5),  # below 1-eps, A>0: unclipped, gradient -A*r = -0.5
    (0.5, -1.0, +0.8, 0.0),   # below 1-eps, A<0: clipped at 0.8, no gradient
    (1.1, +2.0, -2.2, -2.2),  # inside the trust region
])
def test_clipped_surrogate(ratio, adv, expected, grad):
    loss, stats, new_logp = _loss([ratio], [adv])
    assert float(loss.detach()) == pytest.approx(expected, rel=1e-6)
    loss.backward()
    assert float(new_logp.grad[0]) == pytest.approx(grad, abs=1e-6)  # d loss / d logp
    assert stats["clipfrac"] == (1.0 if abs(ratio - 1) > 0.2 else 0.0)


def test_surrogate_batch_stats_and_mask():
    ratios = [1.5, 1.5, 0.5, 0.5, 1.1]
    advs = [1.0, -1.0, 1.0, -1.0, 2.0]
    loss, stats, _ = _loss(ratios, advs)
    assert float(loss.detach()) == pytest.approx((-1.2 + 1.5 - 0.5 + 0.8 - 2.2) / 5, rel=1e-6)
    assert stats["clipfrac"] == pytest.approx(0.8)
    kl = np.mean([(r - 1) - math.log(r) for r in ratios])  # 0.1160108
    assert stats["approx_kl"] == pytest.approx(kl, rel=1e-5)
    assert stats["old_approx_kl"] == pytest.approx(np.mean([-math.log(r) for r in ratios]), rel=1e-5)
    # masked-out entries (even inf / nan) do not count
    mask = torch.tensor([1, 1, 1, 1, 1, 0, 0], dtype=torch.bool)
    loss_m, stats_m, _ = _loss(ratios + [float("inf"), 1.0], advs + [1.0, float("nan")], mask=mask)
    assert float(loss_m.detach()) == pytest.approx(float(loss.detach()), rel=1e-6)
    assert stats_m["n"] == 5 and stats_m["approx_kl"] == pytest.approx(kl, rel=1e-5)


def test_value_loss_clipping_and_total():
    new_v = torch.tensor([1.0, 1.0])
    old_v = torch.tensor([0.0, 0.9])
    ret = torch.tensor([2.0, 0.0])
    z = torch.zeros(2)
    ent = torch.tensor([1.5, 2.5])
    # sample 0: unclipped (1-2)^2 = 1, clipped v = 0.2 -> (0.2-2)^2 = 3.24 -> max 3.24
    # sample 1: change 0.1 is inside the clip range -> 1; v_loss = 0.5 * mean(3.24, 1) = 1.06
    loss, s = ppo_loss(z, z, z, new_v, old_v, ret, ent, clip_coef=0.2, vf_coef=0.5, ent_coef=0.01,
                       clip_vloss=True, norm_adv=False)
    assert s["v_loss"] == pytest.approx(1.06, rel=1e-6)
    assert s["pg_loss"] == pytest.approx(0.0) and s["entropy"] == pytest.approx(2.0)
    assert float(loss) == pytest.approx(0.5 * 1.06 - 0.01 * 2.0, rel=1e-6)
    _, s2 = ppo_loss(z, z, z, new_v, old_v, ret, ent, clip_coef=0.2, vf_coef=0.5, ent_coef=0.01,
                     clip_vloss=False, norm_adv=False)
    assert s2["v_loss"] == pytest.approx(0.5 * (1 + 1) / 2, rel=1e-6)
    # scalar entropy (state-independent std) is accepted
    _, s3 = ppo_loss(z, z, z, new_v, old_v, ret, torch.tensor(3.0), clip_coef=0.2, vf_coef=0.5,
                     ent_coef=0.01, clip_vloss=True, norm_adv=False)
    assert s3["entropy"] == pytest.approx(3.0)


def test_advantage_normalisation():
    adv = torch.tensor([1.0, 2.0, 3.0, 100.0])
    mask = torch.tensor([True, True, True, False])
    out = normalize_advantages(adv, mask)
    z = 1 / math.sqrt(2 / 3)  # population std of (1, 2, 3)
    np.testing.assert_allclose(out.numpy(), [-z, 0, z, 0], rtol=1e-5)
    assert float(masked_mean(adv, mask)) == pytest.approx(2.0)
    # ppo_loss(norm_adv=True) == ppo_loss on the normalised advantages
    ratio = torch.tensor([1.3, 0.9, 1.0, 1.0])
    lp = torch.log(ratio)
    z0 = torch.zeros(4)
    a, _ = ppo_loss(lp, z0, adv, z0, z0, z0, z0, clip_coef=0.2, vf_coef=0, ent_coef=0,
                    clip_vloss=False, mask=mask, norm_adv=True)
    b, _ = ppo_loss(lp, z0, out, z0, z0, z0, z0, clip_coef=0.2, vf_coef=0, ent_coef=0,
                    clip_vloss=False, mask=mask, norm_adv=False)
    assert float(a) == pytest.approx(float(b), rel=1e-6)


def test_explained_variance():
    y = np.array([1.0, 2.0, 3.0, 4.0])
    assert explained_variance(y, y) == pytest.approx(1.0)
    assert explained_variance(np.full(4, 2.5), y) == pytest.approx(0.0)


# --------------------------------------------------------------------------- running norm

def test_running_norm():
    rng = np.random.default_rng(0)
    data = [rng.normal(3.0, 2.0, size=n) for n in (1, 7, 100, 33)]
    rn = RunningNorm()
    for x in data:
        rn.update(x)
    allx = np.concatenate(data)
    assert rn.count == allx.size
    assert float(rn.mean) == pytest.approx(allx.mean(), rel=1e-12)
    assert float(rn.var) == pytest.approx(allx.var(), rel=1e-12)
    y = rn.normalize(allx.astype(np.float32))
    assert y.dtype == np.float32 and abs(y.mean()) < 1e-5 and y.std() == pytest.approx(1.0, rel=1e-4)
    np.testing.assert_allclose(rn.denormalize(y), allx, rtol=1e-5, atol=1e-5)
    t = torch.from_numpy(allx.astype(np.float32))
    np.testing.assert_allclose(rn.normalize(t).numpy(), y, rtol=1e-6)
    # masked updates, state round trip
    rn2 = RunningNorm()
    rn2.update(np.array([1.0, 1e9, 3.0]), mask=np.array([True, False, True]))
    assert float(rn2.mean) == pytest.approx(2.0) and float(rn2.var) == pytest.approx(1.0)
    rn3 = RunningNorm()
    rn3.load_state_dict(rn.state_dict())
    assert float(rn3.mean) == float(rn.mean) and rn3.count == rn.count
    clipped = RunningNorm(clip=1.0)
    clipped.update(np.array([0.0, 2.0]))
    assert float(clipped.normalize(np.array([100.0]))[0]) == 1.0
