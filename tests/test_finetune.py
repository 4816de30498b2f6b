"""Fine-tuning machinery: phase schedules, KL penalty, critic-only updates, warm starts,
privileged critic features, and the collector's row flags (hand-computed where possible)."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from escort_agent import train
from escort_agent.model import build_model
from escort_agent.ppo import gaussian_kl, ppo_loss
from escort_agent.rollout import Collector, RolloutBuffer, advantages
from escort_agent.train_config import TrainConfig
from escort_agent.warm_start import load_weights_from, warm_start
from escort_agent.updates import Batch, PPOCoefs, ppo_update
from escort_sim import privileged
from escort_sim.config import ConfigError, SimConfig
from escort_sim.env import EscortEnv

SMALL = SimConfig().replace(**{"escorts.count": 2, "escorts.max_count": 2, "obstacles.count": 5})


# ----------------------------------------------------------------------------- schedules

def test_phase_boundaries_and_lr_factors():
    tc = TrainConfig(total_steps=1000, distill_steps=100, critic_warmup_steps=50, actor_lr_warmup_steps=200,
                     ref_kl_coef=0.4, ref_kl_anneal_steps=100, anneal_lr=True)
    assert [tc.phase(s) for s in (0, 99, 100, 149, 150, 999)] == \
        ["distill", "distill", "critic_warmup", "critic_warmup", "ppo", "ppo"]
    assert tc.lr_factors(0) == (1.0, 1.0)
    assert tc.lr_factors(100) == (0.0, pytest.approx(0.9))          # actor frozen in the warm-up
    a, c = tc.lr_factors(250)                                     # half-way up the actor ramp
    assert a == pytest.approx(0.75 * 0.5) and c == pytest.approx(0.75)
    assert tc.lr_factors(990)[1] == pytest.approx(0.05)           # the 5% floor
    assert tc.ref_kl(120) == 0.0                                  # no penalty before PPO
    assert tc.ref_kl(150) == pytest.approx(0.4) and tc.ref_kl(200) == pytest.approx(0.2)
    assert tc.ref_kl(400) == 0.0
    assert tc.dagger_beta(0) == 1.0
    # without a teacher there is no distillation phase
    assert TrainConfig(teacher="", distill_steps=100).phase(0) == "ppo"


def test_lr_anneal_steps_sets_the_annealing_horizon_apart_from_the_run_length():
    short = TrainConfig(total_steps=300, lr_anneal_steps=1200, teacher="")
    long = TrainConfig(total_steps=1200, teacher="")                 # the same schedule, run to its end
    for step in (0, 150, 299):
        assert short.lr_factors(step) == long.lr_factors(step)
    assert short.lr_factors(299)[0] == pytest.approx(1 - 299 / 1200)  # not 1 - 299/300
    assert TrainConfig(total_steps=300, teacher="").lr_factors(299)[0] == pytest.approx(0.05)
    assert TrainConfig(total_steps=300, lr_anneal_steps=100, teacher="").lr_factors(200)[0] == pytest.approx(0.05)
    assert TrainConfig(total_steps=300, lr_anneal_steps=1200, anneal_lr=False, teacher="").lr_factors(299) == (1.0, 1.0)
    with pytest.raises(ConfigError, match=r"train.lr_anneal_steps=-1 is invalid: expected >= 0"):
        TrainConfig(lr_anneal_steps=-1)


def test_kickstart_schedule():
    tc = TrainConfig(total_steps=1000, teacher="", critic_warmup_steps=100, kickstart="interceptor",
                     kickstart_coef=2.0, kickstart_anneal_steps=400)
    assert tc.kick(50) == 0.0                                     # not in the critic warm-up
    assert tc.kick(100) == pytest.approx(2.0) and tc.kick(300) == pytest.approx(1.0)
    assert tc.kick(500) == 0.0 and tc.kick(900) == 0.0
    assert TrainConfig(teacher="", kickstart="static", kickstart_coef=0.3).kick(10 ** 6) == pytest.approx(0.3)
    assert TrainConfig().kick(10 ** 7) == 0.0


@pytest.mark.parametrize("kw,match", [
    ({"critic_warmup_steps": -1}, "train.critic_warmup_steps=-1"),
    ({"ref_kl_coef": -0.1}, "train.ref_kl_coef=-0.1"),
    ({"arch": "paper", "separate_critic": True}, "train.separate_critic=True"),
    ({"kickstart": "goal", "kickstart_coef": 1.0}, "train.kickstart='goal'"),
    ({"kickstart": "interceptor"}, "train.kickstart_coef=0.0 is invalid: expected > 0 with train.kickstart"),
    ({"kickstart_coef": 0.5}, "train.kickstart_coef=0.5"),
    ({"kickstart": "static", "kickstart_coef": 1.0, "kickstart_anneal_steps": -1}, "train.kickstart_anneal_steps"),
])
def test_bad_train_keys(kw, match):
    with pytest.raises(ConfigError, match=match):
        TrainConfig(**kw)


# ----------------------------------------------------------------------------- loss pieces

def test_gaussian_kl_hand_computed():
    mean = torch.tensor([[1.0, 0.0]])
    ref = torch.tensor([[0.0, 0.0]])
    ls = torch.log(torch.tensor([1.0, 2.0]))
    rls = torch.log(torch.tensor([2.0, 2.0]))
    # dim 0: log(2/1) + (1 + 1) / 8 - 0.5; dim 1: 0 + 4 / 8 - 0.5 = 0
    expect = math.log(2.0) + 2.0 / 8.0 - 0.5
    assert float(gaussian_kl(mean, ls, ref, rls)) == pytest.approx(expect, rel=1e-6)
    assert float(gaussian_kl(ref, rls, ref, rls)) == pytest.approx(0.0, abs=1e-7)


def test_ppo_loss_pg_coef_zero_is_value_only():
    g = torch.Generator().manual_seed(0)
    M = 16
    args = [torch.randn(M, generator=g) for _ in range(6)]
    ent = torch.full((M,), 0.3)
    loss, st = ppo_loss(*args, ent, vf_coef=0.5, ent_coef=0.1, pg_coef=0.0)
    assert float(loss) == pytest.approx(0.5 * st["v_loss"], rel=1e-6)
    loss1, st1 = ppo_loss(*args, ent, vf_coef=0.5, ent_coef=0.1)
    assert float(loss1) == pytest.approx(st1["pg_loss"] - 0.1 * 0.3 + 0.5 * st1["v_loss"], rel=1e-5)


def _batch(model, M=64, seed=0, extra_dim=0):
    g = torch.Generator().manual_seed(seed)
    obs = torch.rand((M,) + model.obs_shape, generator=g)
    with torch.no_grad():
        mean, log_std, v = model(obs, torch.rand(M, extra_dim, generator=g) if extra_dim else None)
    act = mean + torch.exp(log_std) * torch.randn(M, 2, generator=g)
    from escort_agent.model import gaussian_log_prob

    return Batch(inputs=model.prepare(obs), actions=act, logp=gaussian_log_prob(act, mean, log_std).detach(),
                 advantages=torch.randn(M, generator=g), value_targets=torch.randn(M, generator=g),
                 old_values=v.detach(), ref_mean=torch.zeros(M, 2))


def test_critic_only_update_leaves_the_actor_untouched():
    torch.manual_seed(0)
    model = build_model("compact", cfg=SMALL, separate_critic=True)
    actor, critic = train.split_params(model)
    opt = torch.optim.Adam([{"params": actor, "lr": 0.0}, {"params": critic, "lr": 1e-3}])
    before = {k: v.clone() for k, v in model.state_dict().items()}
    ppo_update(model, opt, _batch(model), PPOCoefs(pg=0.0), epochs=2, minibatch_size=16,
               gen=torch.Generator().manual_seed(1))
    after = model.state_dict()
    for k in before:
        same = torch.equal(before[k], after[k])
        assert same == (not k.startswith(("critic_encoder.", "critic_head."))), k


def test_ref_kl_penalty_pulls_the_mean_toward_the_reference():
    torch.manual_seed(0)
    model = build_model("compact", cfg=SMALL)
    b = _batch(model)
    b = Batch(**{**b.__dict__, "advantages": torch.zeros(len(b)), "ref_mean": torch.full((len(b), 2), 1.0)})
    opt = torch.optim.Adam(model.parameters(), lr=3e-3)
    ls = model.clamped_log_std().detach()

    def kl():
        with torch.no_grad():
            return float(gaussian_kl(model.forward_prepared(b.inputs)[0], ls, b.ref_mean, ls).mean())
    k0 = kl()
    for _ in range(5):
        st = ppo_update(model, opt, b, PPOCoefs(ref_kl=1.0, vf=0.0), epochs=1, minibatch_size=64,
                        gen=torch.Generator().manual_seed(2), ref_log_std=ls)
    assert "ref_kl" in st and kl() < 0.8 * k0
    with pytest.raises(ValueError, match="ref_kl > 0 needs"):
        ppo_update(model, opt, b, PPOCoefs(ref_kl=1.0), epochs=1, minibatch_size=64,
                   gen=torch.Generator().manual_seed(2))


def test_kickstart_term_hand_computed_and_pulls_the_mean_to_the_teacher():
    """With zero advantages and vf = 0 the loss is kick * mean((mu - a)^2) (hand-computed from
    the model's means), the stat kick_bc is that MSE, and a few updates shrink it."""
    torch.manual_seed(0)
    model = build_model("compact", cfg=SMALL)
    b = _batch(model)
    label = torch.full((len(b), 2), 0.8)
    b = Batch(**{**b.__dict__, "advantages": torch.zeros(len(b)), "teacher_actions": label})
    with torch.no_grad():
        mse0 = float(((model.forward_prepared(b.inputs)[0] - label) ** 2).mean())
    head = model.actor_head[-1].weight

    def sgd_delta(kick: float) -> torch.Tensor:
        w0 = {k: v.clone() for k, v in model.state_dict().items()}
        opt = torch.optim.SGD(model.parameters(), lr=1e-3)
        st = ppo_update(model, opt, b, PPOCoefs(kick=kick, vf=0.0, ent=0.0, max_grad_norm=1e9), epochs=1,
                        minibatch_size=64, gen=torch.Generator().manual_seed(2))
        assert st["kick_bc"] == pytest.approx(mse0, rel=1e-5)
        d = head.detach() - w0["actor_head.2.weight"]
        model.load_state_dict(w0)
        return d
    # zero advantages: the only gradient is the kick term's, linear in its weight
    d1, d2 = sgd_delta(1.0), sgd_delta(2.0)
    assert float(d1.abs().max()) > 0 and torch.allclose(d2, 2 * d1, rtol=1e-4, atol=1e-9)
    opt = torch.optim.Adam(model.parameters(), lr=3e-3)
    for _ in range(5):
        st = ppo_update(model, opt, b, PPOCoefs(kick=1.0, vf=0.0), epochs=1, minibatch_size=64,
                        gen=torch.Generator().manual_seed(2))
    assert st["kick_bc"] < 0.8 * mse0
    with pytest.raises(ValueError, match="kick > 0 needs"):
        ppo_update(model, opt, _batch(model), PPOCoefs(kick=1.0), epochs=1, minibatch_size=64,
                   gen=torch.Generator().manual_seed(2))


def test_kickstart_rollout_stores_the_teachers_actions_at_the_visited_states():
    """LocalRollouts with kickstart: the PPO behaviour executes its own samples and stores the
    interceptor's action at each state as the label (recomputed here from a twin env)."""
    from escort_agent.rollout import LocalRollouts
    from escort_sim.baselines import Interceptor

    model = build_model("compact", cfg=SMALL)
    envs = [EscortEnv(SMALL, 2, seed=5) for _ in range(2)]
    r = LocalRollouts(envs[0], model, teacher="", central_critic=False, gen=torch.Generator().manual_seed(0),
                      bf16=False, ret_norm=None, kickstart="interceptor")
    buf = RolloutBuffer.allocate(6, r.N, model.input_shape, labels=True)
    r.collect(buf, "ppo", 0.0)
    twin, obs, teacher = envs[1], envs[1].reset(), Interceptor()
    for t in range(6):
        want = teacher(obs, twin).reshape(r.N, 2)
        assert torch.allclose(buf.labels[t], torch.from_numpy(want)), t
        obs = twin.step(buf.actions[t].numpy().reshape(2, -1, 2))[0]
    assert not torch.equal(buf.labels, buf.actions)  # it executed (and stored) its own samples


def test_kickstart_is_refused_where_it_does_not_apply(tmp_path, capsys):
    rc = train.main(["--escorts", "0", "--out", str(tmp_path / "k"), "--no-progress",
                     "--set", "payload.control=policy", "--set", "train.teacher=",
                     "--set", "train.kickstart=interceptor", "--set", "train.kickstart_coef=1"])
    assert rc == 2 and "train.kickstart='interceptor' kickstarts escorts" in capsys.readouterr().err


# ----------------------------------------------------------------------------- warm starts

def test_warm_start_into_separate_central_critic_keeps_actor_and_value():
    torch.manual_seed(0)
    src = build_model("compact", cfg=SMALL, log_std_init=-0.7)
    dst = build_model("compact", cfg=SMALL, separate_critic=True, critic_extra_dim=privileged.feature_dim(SMALL))
    rep = load_weights_from(dst, src.state_dict())
    assert rep["widened"] == ["critic_head.0.weight"] and rep["from_actor"]
    assert all(k.startswith("extra_encoder.") for k in rep["fresh"])
    obs = torch.rand(8, *src.obs_shape)
    extra = torch.rand(8, dst.critic_extra_dim)
    with torch.no_grad():
        assert torch.equal(src.forward_actor(obs)[0], dst.forward_actor(obs)[0])
        assert torch.allclose(src.value(obs), dst.value(obs, extra), atol=1e-6)


def test_init_that_does_not_fit_exits_2(tmp_path, capsys):
    other = build_model("compact", n_beams=256, history=3, max_speed=3.0)
    torch.save({"model": other.state_dict()}, tmp_path / "ck.pt")
    (tmp_path / "junk.pt").write_text("not a checkpoint")
    argv = ["--escorts", "2", "--obstacles", "5", "--total-steps", "200", "--out", str(tmp_path / "r"),
            "--no-progress", "--set", "train.eval_episodes=1", "--init"]
    for name, match in (("ck.pt", "does not fit this network: actor tensors"),
                        ("missing.pt", "expected an existing checkpoint file"),
                        ("junk.pt", "is not a readable checkpoint")):
        assert train.main(argv + [str(tmp_path / name)]) == 2
        assert match in capsys.readouterr().err
    assert not (tmp_path / "r").exists()  # checked before any work


def test_distill_then_finetune_with_every_lever(tmp_path):
    """Distil briefly, then fine-tune from its checkpoint with a critic warm-up, actor ramp, KL
    penalty and a centralised critic: the distilled policy is exported at the hand-over, the
    actor does not move during the warm-up, and the final export is an ordinary policy."""
    base = ["--escorts", "2", "--obstacles", "5", "--no-progress", "--set", "train.num_envs=4",
            "--set", "train.rollout_steps=16", "--set", "train.eval_episodes=2", "--set", "train.eval_every=0",
            "--set", "train.bf16=false", "--set", "train.threads=1"]
    d = tmp_path / "distill"
    assert train.main(base + ["--out", str(d), "--total-steps", "400", "--set", "train.distill_steps=400"]) == 0
    ck = torch.load(d / "checkpoint.pt", weights_only=False)
    f = tmp_path / "ft"
    argv = base + ["--out", str(f), "--total-steps", "600", "--init", str(d / "checkpoint.pt"),
                   "--set", "train.teacher=", "--set", "train.critic_warmup_steps=300",
                   "--set", "train.actor_lr_warmup_steps=100", "--set", "train.ref_kl_coef=0.5",
                   "--set", "train.central_critic=true", "--set", "train.separate_critic=true",
                   "--set", "train.kickstart=interceptor", "--set", "train.kickstart_coef=0.5"]
    assert train.main(argv) == 0
    ck2 = torch.load(f / "checkpoint.pt", weights_only=False)
    assert ck2["init_report"]["source_samples"] == ck["global_step"]
    assert ck2["ref"] is not None
    # the reference is the warm-started actor with the fine-tuning std
    ref_w = ck2["ref"]["actor"]["head.2.weight"]
    assert torch.equal(ref_w, ck["model"]["actor_head.2.weight"])
    assert float(ck2["ref"]["log_std"][0]) == pytest.approx(TrainConfig().finetune_log_std)
    # after the warm-up the actor moved (PPO ran), and the critic saw privileged features
    assert not torch.equal(ck2["model"]["actor_head.2.weight"], ck["model"]["actor_head.2.weight"])
    assert "extra_encoder.0.weight" in ck2["model"]
    from escort_agent.policy import load_policy

    pol = load_policy(f / "policy.pt", SMALL)
    assert pol.act(np.zeros((1,) + pol.obs_shape, np.float32)).shape == (1, 2)
    from escort_agent.critic import load_critic

    crit = load_critic(f / "policy.critic.pt")
    assert crit.extra_dim == privileged.feature_dim(SMALL) and crit.meta["train_steps"] == ck2["global_step"]


def test_critic_warmup_run_keeps_the_actor_bit_identical(tmp_path):
    base = ["--escorts", "2", "--obstacles", "5", "--no-progress", "--set", "train.num_envs=4",
            "--set", "train.rollout_steps=16", "--set", "train.eval_episodes=2", "--set", "train.eval_every=0",
            "--set", "train.bf16=false", "--set", "train.threads=1"]
    d = tmp_path / "distill"
    assert train.main(base + ["--out", str(d), "--total-steps", "200", "--set", "train.distill_steps=200"]) == 0
    f = tmp_path / "warm"
    assert train.main(base + ["--out", str(f), "--total-steps", "300", "--init", str(d / "checkpoint.pt"),
                              "--set", "train.teacher=", "--set", "train.critic_warmup_steps=100000",
                              "--set", "train.separate_critic=true"]) == 0
    a = torch.load(d / "checkpoint.pt", weights_only=False)["model"]
    b = torch.load(f / "checkpoint.pt", weights_only=False)["model"]
    for k in a:
        if k.startswith(("actor_encoder.", "actor_head.")):
            assert torch.equal(a[k], b[k]), k
    assert not torch.equal(a["critic_head.2.weight"], b["critic_head.2.weight"])


# ----------------------------------------------------------------------------- privileged features

def test_global_state_hand_checked():
    cfg = SimConfig().replace(**{"escorts.count": 2, "escorts.max_count": 3, "obstacles.count": 2})
    env = EscortEnv(cfg, 1, seed=3)
    env.reset()
    s = env.state
    F = privileged.feature_dim(cfg)
    assert F == 8 + 4 + 5 * 2 + 5 * privileged.MAX_OBSTACLE_SLOTS
    g = privileged.global_state(env)
    assert g.shape == (1, 3, F) and g.dtype == np.float32
    assert not g[0, 2].any()  # slot 2 is empty
    size = cfg.world.size
    rel0 = (s.escort_pos[0, 0] - s.payload_pos[0] + size / 2) % size - size / 2
    np.testing.assert_allclose(g[0, 0, 8:10], rel0 / cfg.lidar.max_range, rtol=1e-5, atol=1e-6)
    # escort 0 sees escort 1 as its first "other" (mask 1) and slot 2 as empty (mask 0)
    assert g[0, 0, 12] == 1.0 and g[0, 0, 17] == 0.0
    np.testing.assert_allclose(g[0, 0, 13:15], g[0, 1, 8:10], rtol=1e-6)
    # obstacles: nearest first, then padding with mask 0
    o = 8 + 4 + 10
    d = [np.hypot(*((s.obstacle_pos[0, i] - s.payload_pos[0] + size / 2) % size - size / 2)) for i in range(2)]
    near = int(np.argmin(d))
    orel = (s.obstacle_pos[0, near] - s.payload_pos[0] + size / 2) % size - size / 2
    np.testing.assert_allclose(g[0, 0, o + 1:o + 3], orel / cfg.reward.cordon_radius, rtol=1e-5, atol=1e-6)
    assert g[0, 0, o] == 1.0 and g[0, 0, o + 5] == 1.0 and g[0, 0, o + 10] == 0.0
    assert g[0, 0, 7] == pytest.approx(2 / 3)


# ----------------------------------------------------------------------------- collector

def test_collector_flags_under_churn_and_gae_cut():
    cfg = SimConfig().replace(**{"escorts.count": 4, "escorts.count_min": 1, "escorts.max_count": 4,
                                 "escorts.churn_prob": 0.2, "obstacles.count": 10, "episode.max_steps": 30})
    env = EscortEnv(cfg, 3, seed=11)
    model = build_model("compact", cfg=cfg)
    col = Collector(env, model.prepare)
    T = 40
    buf = RolloutBuffer.allocate(T, col.N, model.input_shape)

    def behaviour(obs, idx, extra):
        from escort_agent.rollout import Decision

        n = obs.shape[0]
        v = obs.reshape(n, -1).mean(1)  # any deterministic function of the observation
        return Decision(torch.zeros(n, 2), torch.zeros(n, 2), torch.zeros(n), v)

    samples, episodes, last_v = col.collect(buf, behaviour, lambda o, e: o.reshape(o.shape[0], -1).mean(1))
    assert samples == int(buf.valid.sum())
    assert not (buf.dones & buf.truncs).any()
    assert not ((buf.dones | buf.truncs) & ~buf.valid).any()
    assert buf.truncs.any()  # churn makes escorts leave mid-episode
    # where a row was truncated its bootstrap value is V(final obs), which is finite
    assert torch.isfinite(buf.final_values[buf.truncs]).all()
    gae = advantages(buf, last_v, 0.99, 0.95)
    assert torch.isfinite(gae.advantages).all()
    assert (gae.advantages[~buf.valid] == 0).all()
    assert episodes  # 30-step time limit within 40 steps


def test_critic_saved_beside_the_policy_round_trips(tmp_path):
    from escort_agent.critic import critic_path, load_critic, save_critic
    from escort_agent.ppo import RunningNorm

    torch.manual_seed(0)
    model = build_model("compact", cfg=SMALL, separate_critic=True, critic_extra_dim=privileged.feature_dim(SMALL))
    norm = RunningNorm()
    norm.update(np.array([1.0, 3.0, 5.0]))
    path = critic_path(tmp_path / "policy.pt")
    assert path.endswith("policy.critic.pt")
    save_critic(model, path, ret_norm=norm, meta={"k": 1})
    c = load_critic(path)
    obs = np.random.default_rng(0).random((5,) + model.obs_shape, dtype=np.float32)
    ex = np.random.default_rng(1).random((5, model.critic_extra_dim), dtype=np.float32)
    with torch.no_grad():
        want = norm.denormalize(model.value(torch.from_numpy(obs), torch.from_numpy(ex))).numpy()
    np.testing.assert_allclose(c.value(obs, ex), want, rtol=1e-6)
    with pytest.raises(ValueError, match="centralised critic"):
        c.value(obs)
    (tmp_path / "bad.pt").write_text("x")
    with pytest.raises(ValueError, match="not a readable critic file"):
        load_critic(tmp_path / "bad.pt")


def test_prepared_path_equals_the_raw_path():
    """Training runs the nets from ``prepare(obs)`` (stored in the buffer); the exported actor
    runs from raw scans: both must give the same numbers."""
    torch.manual_seed(0)
    obs = torch.rand(6, 3, 3 * 512)
    for arch, kw in (("compact", {"separate_critic": True}), ("compact", {}), ("paper", {})):
        m = build_model(arch, **kw)
        x = m.prepare(obs)
        assert tuple(x.shape[1:]) == m.input_shape
        with torch.no_grad():
            a, b = m(obs), m.forward_prepared(x)
            for u, v in zip(a, b):
                assert torch.equal(u, v)
            assert torch.equal(m.value(obs), m.value_prepared(x))
            assert torch.equal(m.actor_module()(obs), m.actor_module().prepared(x))
    assert build_model("compact").input_shape == (9, 128)


def test_warm_start_from_an_exported_policy_copies_the_actor(tmp_path):
    from escort_agent.export import export_policy
    from escort_agent.policy import load_policy

    torch.manual_seed(0)
    src = build_model("compact", cfg=SMALL)
    export_policy(src, tmp_path / "p.pt", cfg=SMALL, arch="compact", trained=True, train_steps=1234)
    dst = build_model("compact", cfg=SMALL, separate_critic=True)
    rep = warm_start(dst, str(tmp_path / "p.pt"))
    assert rep["source"] == "policy" and rep["source_samples"] == 1234
    assert any(k.startswith("critic_head.") for k in rep["fresh"])  # no critic in a policy file
    obs = np.random.default_rng(0).random((4,) + src.obs_shape, dtype=np.float32)
    want = load_policy(tmp_path / "p.pt", SMALL).act(obs)
    with torch.no_grad():
        got = dst.act_deterministic(torch.from_numpy(obs)).numpy()
    np.testing.assert_allclose(got, want, atol=1e-6)


def test_set_threads_survives_numbas_pool_launch():
    """escort_agent.threads.set_threads(1), then a numba parallel kernel (16 envs): torch's
    OpenMP runtime still runs one thread. In the other order (torch first) numba's pool launch
    set it back to NUMBA_NUM_THREADS, so a 1-thread training ran its torch kernels on two."""
    import subprocess
    import sys

    code = """
import ctypes, glob, os, sys, numpy as np, torch
from escort_agent.threads import set_threads
from escort_sim.config import SimConfig
from escort_sim.env import EscortEnv
gomp = glob.glob(os.path.join(os.path.dirname(torch.__file__), "lib", "libgomp*.so*"))
max_threads = ctypes.CDLL(gomp[0]).omp_get_max_threads if gomp else (lambda: 1)
if sys.argv[1] == "torch-first":
    torch.set_num_threads(1)
set_threads(1)
env = EscortEnv(SimConfig(), 16, seed=0)
env.reset()
env.step(np.zeros((16, env.max_escorts, 2), np.float32))
print(max_threads())
"""
    env = {**__import__("os").environ, "NUMBA_NUM_THREADS": "2"}
    got = [subprocess.run([sys.executable, "-c", code, order], capture_output=True, text=True, env=env,
                          timeout=300) for order in ("fresh", "torch-first")]
    for r in got:
        assert r.returncode == 0, r.stderr[-2000:]
        assert r.stdout.strip().splitlines()[-1] == "1"
