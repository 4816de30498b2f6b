"""A few iterations of CleanRL-style shared-parameter PPO through ``EscortVectorEnv``.

The loop is the usual single-file one (rollout of T steps over all sub-environments, GAE with
the SAME_STEP final observations for bootstrapping at truncation, clipped surrogate + value loss,
samples of empty slots masked with ``infos["active"]``). What must hold afterwards: the trained
policy earns a clearly higher mean reward than the untrained one on the same held-out episodes
(seeded, sampled actions with the same torch seed). With 3 escorts among 30 obstacles, random
3 m/s-scale actions make escorts collide (reward -1 ends the episode); a few thousand samples
are enough to learn to cause fewer collisions. A wrapper that misaligned rewards, observations
or episode ends would not learn this.
"""

from __future__ import annotations

import numpy as np
import pytest

torch = pytest.importorskip("torch")
pytest.importorskip("gymnasium")

from escort_rl import EscortVectorEnv, make_config  # noqa: E402

CFG = make_config(3, 30)
WORLDS, T, ITERS = 32, 64, 12
GAMMA, LAM, CLIP = 0.99, 0.95, 0.2


class TinyAgent(torch.nn.Module):
    """Newest scan of each channel, min-pooled 512 -> 32 beams; a tanh layer; Gaussian head."""

    def __init__(self, n_beams: int = 512, pooled: int = 32, hidden: int = 64):
        super().__init__()
        self.n_beams, self.pooled = n_beams, pooled
        self.body = torch.nn.Sequential(torch.nn.Linear(3 * pooled, hidden), torch.nn.Tanh())
        self.mu = torch.nn.Linear(hidden, 2)
        self.v = torch.nn.Linear(hidden, 1)
        self.log_std = torch.nn.Parameter(torch.zeros(2))

    def forward(self, obs: torch.Tensor):  # obs (N, H, 3 R)
        x = obs[:, -1].reshape(-1, 3, self.pooled, self.n_beams // self.pooled).amin(-1).reshape(-1, 3 * self.pooled)
        h = self.body(x)
        return torch.distributions.Normal(self.mu(h), self.log_std.exp()), self.v(h).squeeze(-1)


def evaluate(agent: TinyAgent, seed: int, steps: int = T) -> float:
    """Mean per-escort reward over ``steps`` steps of held-out episodes (fixed env and torch seeds)."""
    env = EscortVectorEnv(CFG, WORLDS, seed=seed, copy=False)
    obs, _ = env.reset(seed=seed)
    gen = torch.Generator().manual_seed(seed)
    total, count = 0.0, 0
    with torch.no_grad():
        for _ in range(steps):
            dist, _ = agent(torch.as_tensor(obs))
            a = dist.mean + dist.stddev * torch.randn(dist.mean.shape, generator=gen)
            obs, r, _, _, info = env.step(a.numpy())
            total += float(r[info["active"]].sum())
            count += int(info["active"].sum())
    return total / count


def train(agent: TinyAgent, seed: int) -> list[float]:
    env = EscortVectorEnv(CFG, WORLDS, seed=seed)
    N = env.num_envs
    opt = torch.optim.Adam(agent.parameters(), lr=3e-3)
    obs, _ = env.reset(seed=seed)
    obs = torch.as_tensor(obs)
    history = []
    for _ in range(ITERS):
        buf = {k: [] for k in ("obs", "act", "logp", "rew", "done", "val", "mask", "final_val")}
        for _ in range(T):
            with torch.no_grad():
                dist, v = agent(obs)
                a = dist.sample()
            nxt, r, term, trunc, info = env.step(a.numpy())
            final_v = torch.zeros(N)
            if "final_obs" in info:  # bootstrap truncated episodes from their last observation
                idx = np.flatnonzero(info["_final_obs"] & trunc & ~term)
                if idx.size:
                    with torch.no_grad():
                        final_v[idx] = agent(torch.as_tensor(np.stack(info["final_obs"][idx])))[1]
            for k, x in (("obs", obs), ("act", a), ("logp", dist.log_prob(a).sum(-1)), ("val", v),
                         ("rew", torch.as_tensor(r)), ("done", torch.as_tensor(term | trunc)),
                         ("mask", torch.as_tensor(info["active"])), ("final_val", final_v)):
                buf[k].append(x)
            obs = torch.as_tensor(nxt)
        with torch.no_grad():
            next_v = agent(obs)[1]
        adv, last = torch.zeros(T, N), torch.zeros(N)
        for t in reversed(range(T)):
            done = buf["done"][t].float()
            following = next_v if t == T - 1 else buf["val"][t + 1]
            boot = (1 - done) * following + buf["final_val"][t]
            delta = buf["rew"][t] + GAMMA * boot - buf["val"][t]
            last = delta + GAMMA * LAM * (1 - done) * last
            adv[t] = last
        ret = adv + torch.stack(buf["val"])
        O, A, LP = torch.cat(buf["obs"]), torch.cat(buf["act"]), torch.cat(buf["logp"])
        ADV, RET, M = adv.reshape(-1), ret.reshape(-1), torch.cat(buf["mask"]).float()
        for _ in range(4):
            for idx in torch.randperm(len(O)).split(1024):
                dist, v = agent(O[idx])
                ratio = (dist.log_prob(A[idx]).sum(-1) - LP[idx]).exp()
                ad = (ADV[idx] - ADV[idx].mean()) / (ADV[idx].std() + 1e-8)
                pg = -torch.min(ratio * ad, ratio.clamp(1 - CLIP, 1 + CLIP) * ad)
                loss = ((pg + 0.5 * (v - RET[idx]) ** 2) * M[idx]).sum() / M[idx].sum().clamp(min=1)
                opt.zero_grad()
                loss.backward()
                opt.step()
        history.append(float((torch.stack(buf["rew"]).reshape(-1) * M).sum() / M.sum()))
    return history


@pytest.mark.slow
def test_ppo_through_the_vector_env_learns():
    torch.manual_seed(0)
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        agent = TinyAgent()
        before = evaluate(agent, seed=1000)
        history = train(agent, seed=0)
        after = evaluate(agent, seed=1000)
    finally:
        torch.set_num_threads(threads)
    assert all(np.isfinite(history))
    # measured with torch seeds 0-3 (training seed = torch seed): -0.022 .. -0.034 before,
    # -0.004 .. +0.003 after (a gap of 0.018 or more); the margin is well under that gap
    assert after > before + 0.007, f"no learning: mean reward {before:.4f} -> {after:.4f} (history {history})"
