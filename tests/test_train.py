"""escort-train end to end: a small learning test that can fail, export, resume, bad input."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from escort_agent import train
from escort_agent.policy import TorchPolicyController, load_policy
from escort_sim.config import SimConfig
from escort_sim.evaluation import run_episodes
from escort_sim.metrics import summarize


def _success(cfg, policy_path, episodes=60, seed=99):
    ctrl = TorchPolicyController(load_policy(policy_path, cfg))
    return summarize(run_episodes(cfg, ctrl, episodes, seed, progress=False))["success_rate"]


@pytest.mark.slow
def test_ppo_from_scratch_clearly_improves_one_escort(tmp_path):
    """1 escort, no obstacles: an untrained policy stands still and the payload often runs
    into it; PPO must learn to keep clear (budget: well under 2 minutes)."""
    torch.set_num_threads(1)  # tiny batches: one thread, and no OpenMP spinning on a busy machine
    sim = SimConfig().replace(**{"escorts.count": 1, "escorts.max_count": 1, "obstacles.count": 0,
                                 "episode.max_steps": 400})
    tc = train.TrainConfig(total_steps=40_000, num_envs=32, rollout_steps=64, epochs=4, minibatch_size=1024,
                           lr=1e-3, teacher="", eval_every=0, eval_episodes=20, seed=5, eval_seed=6,
                           threads=1)
    from escort_agent.export import export_untrained

    export_untrained(tmp_path / "untrained.pt", sim)
    before = _success(sim, tmp_path / "untrained.pt")
    result = train.train_ppo(sim, tc, tmp_path / "run", progress=False)
    after = _success(sim, tmp_path / "run" / "policy.pt")
    assert result["samples"] >= 40_000
    assert after >= before + 0.15, (before, after)
    assert after >= 0.8, (before, after)


def test_short_run_writes_everything_and_resumes(tmp_path):
    out = tmp_path / "run"
    argv = ["--escorts", "2", "--obstacles", "5", "--total-steps", "1500", "--out", str(out), "--no-progress",
            "--set", "train.num_envs=4", "--set", "train.rollout_steps=16", "--set", "train.eval_episodes=2",
            "--set", "train.eval_every=0", "--set", "train.distill_steps=500", "--set", "train.bf16=false",
            "--set", "train.threads=1"]
    assert train.main(argv) == 0
    for name in ("config.json", "checkpoint.pt", "policy.pt", "evals.jsonl"):
        assert (out / name).is_file(), name
    saved = json.loads((out / "config.json").read_text())
    assert saved["sim"]["escorts"]["count"] == 2 and saved["train"]["total_steps"] == 1500
    ck = torch.load(out / "checkpoint.pt", weights_only=False)
    first_steps = ck["global_step"]
    meta = load_policy(out / "policy.pt", SimConfig().replace(**{"escorts.count": 2, "escorts.max_count": 2,
                                                                  "obstacles.count": 5})).meta
    assert meta["trained"] is True and meta["train_steps"] == first_steps
    # resume: continues from the checkpoint with the saved config, to a larger budget
    assert train.main(["--out", str(out), "--resume", "--total-steps", "3000", "--no-progress"]) == 0
    ck2 = torch.load(out / "checkpoint.pt", weights_only=False)
    assert ck2["global_step"] >= 3000 > first_steps and ck2["update"] > ck["update"]
    assert len(ck2["evals"]) == 2
    assert not any(torch.equal(ck["model"][k], ck2["model"][k]) for k in ck["model"] if "weight" in k)


def test_keep_exports_keeps_every_evaluation(tmp_path):
    """train.keep_exports: one export (and critic) per evaluation, named by its sample count, whose
    metadata carries that evaluation's success; without it no exports/ folder is made."""
    from escort_agent.critic import critic_path, load_critic

    common = ["--escorts", "1", "--obstacles", "3", "--total-steps", "600", "--no-progress",
              "--set", "train.num_envs=4", "--set", "train.rollout_steps=16", "--set", "train.eval_episodes=1",
              "--set", "train.eval_every=128", "--set", "train.distill_steps=200", "--set", "train.bf16=false",
              "--set", "train.threads=1"]
    out = tmp_path / "keep"
    assert train.main(common + ["--out", str(out), "--set", "train.keep_exports=true"]) == 0
    evals = [json.loads(line) for line in (out / "evals.jsonl").read_text().splitlines()]
    kept = sorted((out / "exports").glob("policy_*[0-9].pt"))
    in_loop = evals[:-1]  # the last line is the end-of-run evaluation (policy.pt)
    assert len(in_loop) >= 3 and [p.name for p in kept] == [f"policy_{e['samples']:09d}.pt" for e in in_loop]
    cfg = SimConfig().replace(**{"escorts.count": 1, "escorts.max_count": 1, "obstacles.count": 3})
    for path, ev in zip(kept, in_loop):
        meta = load_policy(path, cfg).meta
        assert meta["train_steps"] == ev["samples"] and meta["extra"]["eval_success_rate"] == ev["success_rate"]
        assert load_critic(critic_path(path)).meta["train_steps"] == ev["samples"]
    assert train.main(common + ["--out", str(tmp_path / "plain")]) == 0
    assert not (tmp_path / "plain" / "exports").exists()


def test_policy_best_follows_every_evaluation_including_the_last(tmp_path, monkeypatch):
    """policy_best.pt is the export of the highest held-out success, ties to the later one; the
    end-of-run evaluation competes too (it was once left out, so a best final policy was not
    policy_best.pt)."""
    rates = iter([0.2, 0.5, 0.5, 0.9, 0.0, 0.0])
    real = train.evaluate

    def scripted(*a, **kw):
        stats = real(*a, **kw)
        return {**stats, "success_rate": next(rates)}

    monkeypatch.setattr(train, "evaluate", scripted)
    out = tmp_path / "run"
    argv = ["--escorts", "1", "--obstacles", "3", "--total-steps", "600", "--no-progress", "--out", str(out),
            "--set", "train.num_envs=4", "--set", "train.rollout_steps=16", "--set", "train.eval_episodes=1",
            "--set", "train.eval_every=192", "--set", "train.teacher=", "--set", "train.bf16=false",
            "--set", "train.threads=1"]
    assert train.main(argv) == 0
    evals = [json.loads(line) for line in (out / "evals.jsonl").read_text().splitlines()]
    assert [e["success_rate"] for e in evals] == [0.2, 0.5, 0.5, 0.9]  # 3 in the loop (192, 384, 576), then the end
    assert evals[-1]["samples"] > evals[-2]["samples"]
    cfg = SimConfig().replace(**{"escorts.count": 1, "escorts.max_count": 1, "obstacles.count": 3})
    assert load_policy(out / "policy_best.pt", cfg).meta["train_steps"] == evals[-1]["samples"]
    assert load_policy(out / "policy.pt", cfg).meta["train_steps"] == evals[-1]["samples"]


def test_variable_team_spec():
    assert train.team_overrides("1-6")["escorts.count_min"] == 1
    assert train.team_overrides("3")["escorts.max_count"] == 3


@pytest.mark.parametrize("argv,match", [
    (["--escorts", "0"], "--escorts 0 trains nothing unless the payload is the agent"),
    (["--escorts", "-1"], "--escorts '-1' is invalid"),
    (["--escorts", "5-2"], "is invalid"),
    (["--set", "train.lr=-1"], "train.lr=-1.0 is invalid"),
    (["--set", "train.nope=1"], "unknown config key 'nope'"),
    (["--set", "obstacles.count=900"], "obstacles.count=900"),
    (["--resume"], "no checkpoint"),
])
def test_bad_input_exits_2(tmp_path, argv, match, capsys):
    assert train.main(["--out", str(tmp_path / "r")] + argv) == 2
    assert match in capsys.readouterr().err


def test_value_normalisation_run_and_resume(tmp_path):
    """train.norm_value: the critic learns normalised returns; the statistics are checkpointed
    and restored by --resume."""
    out = tmp_path / "run"
    argv = ["--escorts", "2", "--obstacles", "5", "--total-steps", "1200", "--out", str(out), "--no-progress",
            "--set", "train.num_envs=4", "--set", "train.rollout_steps=16", "--set", "train.eval_episodes=2",
            "--set", "train.eval_every=0", "--set", "train.teacher=", "--set", "train.norm_value=true",
            "--set", "train.bf16=false", "--set", "train.threads=1"]
    assert train.main(argv) == 0
    ck = torch.load(out / "checkpoint.pt", weights_only=False)
    rn = ck["ret_norm"]
    assert rn is not None and float(np.asarray(rn["count"])) > 0
    assert float(np.asarray(rn["var"])) != 1.0  # updated from real returns
    assert train.main(["--out", str(out), "--resume", "--total-steps", "2400", "--no-progress"]) == 0
    ck2 = torch.load(out / "checkpoint.pt", weights_only=False)
    assert float(np.asarray(ck2["ret_norm"]["count"])) > float(np.asarray(rn["count"]))


def test_obstacle_curriculum_schedule():
    from escort_agent.train_config import CurriculumStage, parse_curriculum

    assert parse_curriculum("") == ()
    assert parse_curriculum("10:1e6, 30:2000000") == (CurriculumStage(10, 1_000_000), CurriculumStage(30, 2_000_000))
    tc = train.TrainConfig(obstacle_curriculum="10:100,30:200")
    assert [tc.obstacles_at(s, 50) for s in (0, 99, 100, 199, 200, 10**9)] == [10, 10, 30, 30, 50, 50]
    assert train.TrainConfig().obstacles_at(0, 50) == 50
    for bad in ("10", "a:100", "10:0", "-1:100", "10:200,30:200", "10:200,30:100", "10:100,", "10:inf", "10:nan"):
        with pytest.raises(train.ConfigError, match="train.obstacle_curriculum=.* is invalid: expected"):
            train.TrainConfig(obstacle_curriculum=bad)


def test_obstacle_curriculum_switches_the_rollout_env(tmp_path, monkeypatch):
    """The rollouts run each stage's obstacle count in turn, then the sim's; the held-out
    evaluation is always at the sim's count."""
    from escort_agent import rollout

    seen: list[int] = []
    real_set_env = rollout.LocalRollouts.set_env

    def spy(self, env):
        seen.append(env.cfg.obstacles.count)
        real_set_env(self, env)

    evaluated: list[int] = []
    real_evaluate = train.evaluate

    def eval_spy(model, sim, tc, autocast):
        evaluated.append(sim.obstacles.count)
        return real_evaluate(model, sim, tc, autocast)

    monkeypatch.setattr(rollout.LocalRollouts, "set_env", spy)
    monkeypatch.setattr(train, "evaluate", eval_spy)
    # 4 envs x 16 steps x 2 escorts = 128 samples per update
    argv = ["--escorts", "2", "--obstacles", "5", "--total-steps", "640", "--out", str(tmp_path / "run"),
            "--no-progress", "--set", "train.num_envs=4", "--set", "train.rollout_steps=16",
            "--set", "train.eval_episodes=1", "--set", "train.eval_every=0", "--set", "train.teacher=",
            "--set", "train.obstacle_curriculum=0:128,2:384", "--set", "train.bf16=false", "--set", "train.threads=1"]
    assert train.main(argv) == 0
    assert seen == [2, 5]  # the run starts at 0 obstacles, then 2 from sample 128, the sim's 5 from 384
    assert evaluated == [5]


def test_obstacle_curriculum_checks_every_stage_before_training(tmp_path, capsys):
    out = tmp_path / "r"
    assert train.main(["--out", str(out), "--set", "train.obstacle_curriculum=10:100,500:200"]) == 2
    err = capsys.readouterr().err
    assert "the stage with 500 obstacles: obstacles.count=500 is invalid: expected an integer in [0, 200]" in err
    assert not out.exists()


def test_obstacle_curriculum_refuses_ray(tmp_path, capsys):
    assert train.main(["--out", str(tmp_path / "r"), "--ray", "--set", "train.obstacle_curriculum=0:100"]) == 2
    assert "train.obstacle_curriculum='0:100' needs local rollouts" in capsys.readouterr().err


def test_canonical_frame_run_exports_an_equivariant_policy(tmp_path, capsys):
    """train.canonical: a short from-scratch run trains the payload-frame network; its exported
    policy and saved critic rebuild it (the metadata names the option) and the exported actor
    rotates its action with the world; arch=paper refuses the option, and a plain fine-tune
    refuses its weights (exit 2)."""
    from escort_agent.critic import critic_path, load_critic

    out = tmp_path / "run"
    argv = ["--escorts", "2", "--obstacles", "5", "--total-steps", "600", "--out", str(out), "--no-progress",
            "--set", "train.num_envs=4", "--set", "train.rollout_steps=16", "--set", "train.eval_episodes=2",
            "--set", "train.eval_every=0", "--set", "train.teacher=", "--set", "train.canonical=true",
            "--set", "train.bf16=false", "--set", "train.threads=1"]
    assert train.main(argv) == 0
    cfg = SimConfig().replace(**{"escorts.count": 2, "escorts.max_count": 2, "obstacles.count": 5})
    pol = load_policy(out / "policy.pt", cfg)
    assert pol.meta["model_kwargs"]["canonical"] is True
    critic = load_critic(critic_path(out / "policy.pt"))
    assert critic.model.actor_encoder.canonical
    g = torch.Generator().manual_seed(0)
    obs = torch.ones(2, 3, 1536)
    obs[:, :, 512 + 100:512 + 140] = 0.3  # the payload at beams 100-139
    obs[:, :, 1024:] = torch.where(torch.rand(2, 3, 512, generator=g) < 0.1, 0.5, 1.0)
    rolled = torch.roll(obs.reshape(2, 3, 3, 512), 40, dims=-1).reshape(2, 3, 1536)  # 10 sectors
    with torch.no_grad():
        a, b = critic.model.act_deterministic(obs), critic.model.act_deterministic(rolled)
    ang = 10 * 2 * np.pi / 128
    rot = torch.stack((np.cos(ang) * a[:, 0] - np.sin(ang) * a[:, 1], np.sin(ang) * a[:, 0] + np.cos(ang) * a[:, 1]), -1)
    assert torch.allclose(b, rot.float(), atol=1e-5)
    assert train.main(["--out", str(tmp_path / "p"), "--set", "train.arch=paper", "--set", "train.canonical=true"]) == 2
    # its weights read the payload's frame: a plain run may not start from them (nor from its checkpoint)
    for init in (out / "policy.pt", out / "checkpoint.pt"):
        assert train.main(["--escorts", "2", "--obstacles", "5", "--out", str(tmp_path / "ft"), "--init", str(init),
                           "--set", "train.teacher="]) == 2
        assert "was trained with train.canonical=true" in capsys.readouterr().err
