"""``escort-train``: shared-parameter PPO/GAE for escort teams (CleanRL-style, top to bottom).

One policy is shared by every escort: escort slots are flattened into the batch, each gets the
team reward, and rows end where an escort leaves (bootstrapped) or its episode ends.

    escort-train --escorts 3 --obstacles 50 --total-steps 2000000 --out runs/e3
    escort-train --escorts 1-6 --obstacles 50 --total-steps 3000000 --out runs/var
    escort-train --out runs/e3 --resume
    escort-train --escorts 3 --out runs/e3 --ray            # rollouts in Ray actors (--ray auto: a cluster)

Outputs in ``--out``: ``config.json`` (resolved sim + train config), TensorBoard logs,
``checkpoint.pt`` (for ``--resume``), ``evals.jsonl`` (held-out evaluations), ``policy.pt``
(TorchScript export, also written at every evaluation as ``policy_latest.pt``, and as
``policy_best.pt`` whenever the held-out success rate is the best so far; with
``train.keep_exports`` every evaluation's export is also kept as ``exports/policy_<samples>.pt``).
"""

from __future__ import annotations

import argparse
import copy
import dataclasses
import json
import sys
import time
from pathlib import Path
from typing import Optional

import numpy as np

from escort_sim.config import ConfigError, SimConfig, from_dict, parse_set_args, to_dict, with_overrides

from . import run_files
from .train_config import PHASES, TrainConfig
from .warm_start import check_init, warm_start

__all__ = ["TrainConfig", "train_ppo", "main"]

EXIT_BAD_INPUT = 2


def team_overrides(spec: str) -> dict[str, object]:
    """``"3"`` -> a fixed team of 3; ``"1-6"`` -> a random team size per episode with churn;
    ``"0"`` -> no escorts (with ``payload.control=policy``: the payload is the agent)."""
    try:
        if "-" in spec:
            lo, hi = (int(x) for x in spec.split("-", 1))
            if not 1 <= lo <= hi:
                raise ValueError
            return {"escorts.count": hi, "escorts.count_min": lo, "escorts.max_count": hi,
                    "escorts.churn_prob": 0.005}
        k = int(spec)
        if k < 0:
            raise ValueError
        return {"escorts.count": k, "escorts.count_min": 0, "escorts.max_count": max(k, 1)}
    except ValueError:
        raise ConfigError(f"--escorts {spec!r} is invalid: expected K (e.g. 3) or a range LO-HI (e.g. 1-6)") from None


# --------------------------------------------------------------------------- CLI

def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="escort-train", description=__doc__.split("\n")[0])
    p.add_argument("--escorts", default="3", help="team size K or a range LO-HI (default 3)")
    p.add_argument("--obstacles", type=int, default=None, help="obstacle count (default: config, 50)")
    p.add_argument("--total-steps", type=int, default=None, help="samples to train for")
    p.add_argument("--out", required=True, help="run directory (created)")
    p.add_argument("--arch", choices=("compact", "paper"), default=None)
    p.add_argument("--seed", type=int, default=None)
    p.add_argument("--resume", action="store_true", help="continue from OUT/checkpoint.pt")
    p.add_argument("--init", default=None, metavar="CKPT",
                   help="fine-tune: start from this checkpoint's weights (train.init), fresh optimizer")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="override a sim key (obstacles.count=30) or a train key (train.lr=1e-4)")
    p.add_argument("--ray", nargs="?", const="local", default=None, metavar="ADDRESS",
                   help="collect rollouts in Ray actors (train.ray_workers of them): alone, start a local "
                        "Ray instance; 'auto' or HOST:PORT joins a cluster started with 'ray start --head'")
    p.add_argument("--no-progress", action="store_true")
    return p


def resolve(args: argparse.Namespace) -> tuple[SimConfig, TrainConfig]:
    sets = parse_set_args(args.set)
    train_sets = {k[len("train."):]: v for k, v in sets.items() if k.startswith("train.")}
    sim_sets = {k: v for k, v in sets.items() if not k.startswith("train.")}
    sim = with_overrides(SimConfig(), {**team_overrides(args.escorts),
                                       **({"obstacles.count": args.obstacles} if args.obstacles is not None else {}),
                                       **sim_sets})
    tflags: dict[str, object] = dict(train_sets)
    if args.total_steps is not None:
        tflags["total_steps"] = args.total_steps
    if args.arch is not None:
        tflags["arch"] = args.arch
    if args.seed is not None:
        tflags["seed"] = args.seed
    if args.init is not None:
        tflags["init"] = args.init
    train = with_overrides(TrainConfig(), tflags)
    if sim.payload.control == "policy" and (train.teacher not in ("", "goal") or train.central_critic):
        raise ConfigError(f"payload.control=policy trains the payload: set train.teacher= (from scratch) or "
                          f"train.teacher=goal (DAgger of driving straight at the goal), not {train.teacher!r}, "
                          f"and leave train.central_critic false")
    curriculum_sims(sim, train)
    if train.obstacle_curriculum and args.ray is not None:
        raise ConfigError(f"train.obstacle_curriculum={train.obstacle_curriculum!r} needs local rollouts: "
                          f"not with --ray")
    if train.kickstart and (sim.payload.control == "policy" or args.ray is not None):
        raise ConfigError(f"train.kickstart={train.kickstart!r} kickstarts escorts in local rollouts: not with "
                          f"payload.control=policy or --ray")
    if train.teacher == "goal" and sim.payload.control != "policy":
        raise ConfigError("train.teacher=goal drives the payload: it needs --set payload.control=policy")
    if sim.escorts.count == 0 and sim.payload.control != "policy":
        raise ConfigError("--escorts 0 trains nothing unless the payload is the agent (--set payload.control=policy)")
    return sim, train


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    out = Path(args.out)
    try:
        if args.resume:
            ckpt = out / "checkpoint.pt"
            if not ckpt.is_file():
                raise ConfigError(f"--resume: no checkpoint at {ckpt}")
            saved = json.loads((out / "config.json").read_text())
            sim = from_dict(saved["sim"], SimConfig)
            train = from_dict(saved["train"], TrainConfig)
            if args.total_steps is not None:
                train = dataclasses.replace(train, total_steps=args.total_steps)
            sets = parse_set_args(args.set)
            if any(not k.startswith("train.") for k in sets):
                raise ConfigError("--resume keeps the run's sim config: only train.* keys may be --set")
            train = with_overrides(train, {k[len("train."):]: v for k, v in sets.items()})
        else:
            sim, train = resolve(args)
            if train.init:
                check_init(build_for(sim, train), train.init)
    except (ConfigError, ValueError, OSError, KeyError) as exc:
        print(f"escort-train: error: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    result = train_ppo(sim, train, out, resume=args.resume, progress=not args.no_progress, ray_address=args.ray)
    print(json.dumps(result))
    return 0


def curriculum_sims(sim: SimConfig, tc: TrainConfig) -> dict[int, SimConfig]:
    """``{obstacle count: sim config}`` of every ``train.obstacle_curriculum`` stage, each checked
    like any config (ConfigError names the stage) before training starts."""
    out = {}
    for stage in tc.curriculum:
        try:
            out[stage.obstacles] = sim.replace(**{"obstacles.count": stage.obstacles})
        except ConfigError as exc:
            raise ConfigError(f"train.obstacle_curriculum={tc.obstacle_curriculum!r}: the stage with "
                              f"{stage.obstacles} obstacles: {exc}") from None
    return out


# --------------------------------------------------------------------------- training loop

def train_ppo(sim: SimConfig, tc: TrainConfig, out: Path, *, resume: bool = False,
              progress: bool = True, ray_address: Optional[str] = None) -> dict:
    """Train; returns a summary dict (final held-out evaluation included). Read top to bottom:
    setup, then per update: phase and schedules -> collect a rollout -> GAE -> one update ->
    logs, held-out evaluation, checkpoint. ``ray_address`` (not None) collects the rollouts in
    Ray actors (``escort_agent.ray_rollouts``): ``"local"`` starts a Ray instance on this
    machine, ``"auto"`` or ``HOST:PORT`` joins a running cluster (``ray start --head``)."""
    import torch

    from escort_sim.env import EscortEnv
    from escort_sim.privileged import feature_dim

    from .ppo import RunningNorm, explained_variance
    from .rollout import LocalRollouts, RolloutBuffer, advantages, flat
    from .precision import native_bf16
    from .threads import set_threads
    from .updates import PPOCoefs, distill_update, ppo_update

    # ---------------------------------------------------------------- setup
    if tc.kickstart and ray_address is not None:  # before anything is written or built
        raise ConfigError(f"train.kickstart={tc.kickstart!r} needs local rollouts (the Ray actors do not label states)")
    if tc.obstacle_curriculum and ray_address is not None:
        raise ConfigError(f"train.obstacle_curriculum={tc.obstacle_curriculum!r} needs local rollouts "
                          f"(the Ray actors own their envs)")
    stage_sims = curriculum_sims(sim, tc)  # checked before anything is written
    if tc.bf16 and not native_bf16():
        print("escort-train: warning: train.bf16=true on a CPU without native bf16 (AMX or AVX512-BF16): "
              "torch's fallback runs ~10x fewer samples/s than fp32 (train.bf16=false)", file=sys.stderr)
    set_threads(tc.threads)
    out.mkdir(parents=True, exist_ok=True)
    (out / "config.json").write_text(json.dumps({"sim": to_dict(sim), "train": dataclasses.asdict(tc)}, indent=2))
    torch.manual_seed(tc.seed)
    gen = torch.Generator().manual_seed(tc.seed)

    extra_dim = feature_dim(sim) if tc.central_critic else 0
    model = build_for(sim, tc)
    actor_params, critic_params = split_params(model)
    opt = torch.optim.Adam([{"params": actor_params}, {"params": critic_params}], lr=tc.lr, eps=1e-5)
    ret_norm = RunningNorm() if tc.norm_value else None
    run = RunState()
    ref: Optional[Reference] = None
    if resume:
        state = torch.load(out / "checkpoint.pt", weights_only=False)
        model.load_state_dict(state["model"])
        opt.load_state_dict(state["opt"])
        run = RunState(state["global_step"], state["update"], state.get("wall", 0.0), state.get("evals", []),
                       state.get("init_report"))
        gen.set_state(state["gen"])
        if ret_norm is not None and state.get("ret_norm") is not None:
            ret_norm.load_state_dict(state["ret_norm"])
        if state.get("ref") is not None:
            ref = Reference.from_state(model, state["ref"])
    elif tc.init:
        run.init_report = warm_start(model, tc.init)

    def autocast():
        return torch.autocast("cpu", dtype=torch.bfloat16, enabled=tc.bf16)

    def env_seed(update: int) -> int:  # a resumed run or a curriculum stage continues the episode stream
        return tc.seed + 7919 * update

    def rollout_sim(n_obstacles: int) -> SimConfig:  # the curriculum's stage (held-out evals use ``sim``)
        return stage_sims.get(n_obstacles, sim)

    n_obstacles = tc.obstacles_at(run.global_step, sim.obstacles.count)
    if ray_address is None:
        env = EscortEnv(rollout_sim(n_obstacles), tc.num_envs, seed=env_seed(run.update))
        rollouts = LocalRollouts(env, model, teacher=tc.teacher, central_critic=tc.central_critic, gen=gen,
                                 bf16=tc.bf16, ret_norm=ret_norm, kickstart=tc.kickstart, noise_beta=tc.noise_beta)
    else:
        from .ray_rollouts import RayRollouts

        rollouts = RayRollouts(sim, tc, model, env_seed(run.update), ret_norm, address=ray_address)
    buf = RolloutBuffer.allocate(tc.rollout_steps, rollouts.N, model.input_shape, extra_dim,
                                 labels=bool(tc.kickstart))
    teacher = tc.teacher or None
    writer = run_files.tensorboard(out)
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=tc.total_steps, initial=min(run.global_step, tc.total_steps), unit="smp",
                   desc="escort-train", file=sys.stderr, dynamic_ncols=True)
    recent: list = []
    next_eval = (run.global_step // tc.eval_every + 1) * tc.eval_every if tc.eval_every else None
    t_start = time.perf_counter() - run.wall
    last_stats: dict = {}
    timing = {"env_s": 0.0, "policy_s": 0.0, "buffer_gae_s": 0.0, "update_s": 0.0}
    """Wall seconds of this process by part of the loop (the profile bench/train_speed.py prints)."""

    # ---------------------------------------------------------------- updates
    while run.global_step < tc.total_steps:
        if tc.max_wall_s and time.perf_counter() - t_start >= tc.max_wall_s:
            break
        step = run.global_step
        phase = tc.phase(step)
        stage_obstacles = tc.obstacles_at(step, sim.obstacles.count)
        if stage_obstacles != n_obstacles:  # next curriculum stage
            n_obstacles = stage_obstacles
            rollouts.set_env(EscortEnv(rollout_sim(n_obstacles), tc.num_envs, seed=env_seed(run.update)))
        if phase != "distill" and ref is None:
            # reward learning starts here: export the clone, narrow the exploration, keep a
            # frozen copy of the actor as the reference of the KL penalty
            if teacher is not None and tc.distill_end > 0:
                run_files.export(model, out / "policy_distilled.pt", sim, tc, step, ret_norm, {"phase": "distilled"})
                run_files.save_checkpoint(out / "checkpoint_distilled.pt", model, opt, run, gen, ret_norm, None,
                                          time.perf_counter() - t_start)
            if teacher is not None or tc.init:
                with torch.no_grad():
                    model.log_std.fill_(tc.finetune_log_std)
            ref = Reference.snapshot(model)
        f_actor, f_critic = tc.lr_factors(step)
        opt.param_groups[0]["lr"], opt.param_groups[1]["lr"] = tc.lr * f_actor, tc.lr * f_critic

        # collect
        t0 = time.perf_counter()
        samples, episodes, last_v = rollouts.collect(buf, phase, tc.dagger_beta(step))
        run.global_step += samples
        recent = (recent + episodes)[-200:]
        gae = advantages(buf, last_v, tc.gamma, tc.gae_lambda)
        t1 = time.perf_counter()

        # update
        batch = make_batch(buf, gae, ret_norm, ref if tc.ref_kl(step) > 0 else None, autocast, flat)
        if phase == "distill":
            last_stats = distill_update(model, opt, batch, vf_coef=tc.vf_coef, epochs=tc.epochs,
                                        minibatch_size=tc.minibatch_size, gen=gen, bf16=tc.bf16,
                                        max_grad_norm=tc.max_grad_norm)
        else:
            coefs = PPOCoefs(clip=tc.clip_coef, vf=tc.vf_coef, ent=tc.ent_coef,
                             pg=0.0 if phase == "critic_warmup" else 1.0, ref_kl=tc.ref_kl(step),
                             kick=tc.kick(step),
                             clip_vloss=tc.clip_vloss, target_kl=tc.target_kl, max_grad_norm=tc.max_grad_norm)
            last_stats = ppo_update(model, opt, batch, coefs, epochs=tc.epochs, minibatch_size=tc.minibatch_size,
                                    gen=gen, bf16=tc.bf16, ref_log_std=None if ref is None else ref.log_std)
        run.update += 1
        t2 = time.perf_counter()
        for k in ("env_s", "policy_s"):
            timing[k] += rollouts.timing[k]
        timing["buffer_gae_s"] += (t1 - t0) - rollouts.timing["env_s"] - rollouts.timing["policy_s"]
        timing["update_s"] += t2 - t1

        # logs
        valid = buf.valid.reshape(-1)
        last_stats["explained_variance"] = explained_variance(buf.values.reshape(-1)[valid],
                                                              gae.returns.reshape(-1)[valid])
        last_stats["phase"] = float(PHASES.index(phase))
        sps = samples / max(1e-9, t2 - t0)
        succ = float(np.mean([r.success for r in recent])) if recent else float("nan")
        if writer is not None:
            run_files.log_update(writer, run.global_step, last_stats, recent, model, opt,
                        {"sps": sps, "collect_s": t1 - t0, "update_s": t2 - t1,
                         "env_s": rollouts.timing["env_s"], "policy_s": rollouts.timing["policy_s"],
                         "obstacles": float(n_obstacles)})
        if bar is not None:
            bar.update(min(run.global_step, tc.total_steps) - bar.n)
            bar.set_postfix(phase=phase, sps=f"{sps:.0f}", success=f"{succ:.2f}",
                            ev=f"{last_stats['explained_variance']:.2f}")
        if next_eval is not None and run.global_step >= next_eval:
            next_eval += tc.eval_every
            run.evals.append(run_files.record_eval(evaluate(model, sim, tc, autocast), run.global_step,
                                          time.perf_counter() - t_start, out, writer))
            run_files.export(model, out / "policy_latest.pt", sim, tc, run.global_step, ret_norm)
            if tc.keep_exports:
                run_files.export(model, out / "exports" / f"policy_{run.global_step:09d}.pt", sim, tc,
                                 run.global_step, ret_norm, {"eval_success_rate": run.evals[-1]["success_rate"]})
            if _is_best(run.evals):
                _export_best(model, out, sim, tc, run.global_step, ret_norm)
            run_files.save_checkpoint(out / "checkpoint.pt", model, opt, run, gen, ret_norm, ref,
                                      time.perf_counter() - t_start)

    # ---------------------------------------------------------------- the end
    rollouts.close()
    if bar is not None:
        bar.close()
    wall = time.perf_counter() - t_start
    final = run_files.record_eval(evaluate(model, sim, tc, autocast), run.global_step, wall, out, writer)
    run.evals.append(final)
    if _is_best(run.evals):  # the last evaluation competes like every other one
        _export_best(model, out, sim, tc, run.global_step, ret_norm)
    run_files.save_checkpoint(out / "checkpoint.pt", model, opt, run, gen, ret_norm, ref,
                              time.perf_counter() - t_start)
    run_files.export(model, out / "policy.pt", sim, tc, run.global_step, ret_norm,
                     {"final_eval": {k: final[k] for k in ("success_rate", "success_ci95", "breach_time_mean")}})
    if writer is not None:
        writer.close()
    return {"out": str(out), "samples": run.global_step, "updates": run.update,
            "wall_s": round(time.perf_counter() - t_start, 1), "final_eval": final, "last_stats": last_stats,
            "timing": {k: round(v, 3) for k, v in timing.items()}}


# --------------------------------------------------------------------------- pieces of the loop

@dataclasses.dataclass
class RunState:
    """Counters that a checkpoint carries across ``--resume``."""

    global_step: int = 0
    update: int = 0
    wall: float = 0.0
    evals: list = dataclasses.field(default_factory=list)
    init_report: Optional[dict] = None


def split_params(model) -> tuple[list, list]:
    """``(actor, critic)`` parameters: the actor's trunk (shared or not), head and ``log_std``;
    the critic's own trunk (if separate), privileged-feature encoder and head."""
    critic_prefixes = ("critic_encoder.", "critic_head.", "extra_encoder.")
    actor, critic = [], []
    for name, p in model.named_parameters():
        (critic if name.startswith(critic_prefixes) else actor).append(p)
    return actor, critic


def _is_best(evals: list) -> bool:
    """Whether the latest held-out evaluation is the best so far (ties go to the later one)."""
    return evals[-1]["success_rate"] >= max(e["success_rate"] for e in evals)


def _export_best(model, out: Path, sim: SimConfig, tc: TrainConfig, step: int, ret_norm) -> None:
    """``policy_best.pt``, chosen on the held-out eval seed: report final numbers on yet another seed."""
    run_files.export(model, out / "policy_best.pt", sim, tc, step, ret_norm, {"selected_on_eval_seed": tc.eval_seed})


def build_for(sim: SimConfig, tc: TrainConfig):
    """The network that ``tc`` trains on ``sim`` (critic options included)."""
    from escort_sim.privileged import feature_dim

    from .model import build_model

    return build_model(tc.arch, cfg=sim, log_std_init=tc.log_std_init,
                       critic_extra_dim=feature_dim(sim) if tc.central_critic else 0,
                       **({"separate_critic": True} if tc.separate_critic else {}),
                       **({"canonical": True} if tc.canonical else {}))


class Reference:
    """A frozen copy of the actor (mean network + log std): the KL penalty's target."""

    def __init__(self, actor, log_std) -> None:
        self.actor, self.log_std = actor, log_std

    @classmethod
    def snapshot(cls, model) -> "Reference":
        actor = copy.deepcopy(model.actor_module()).eval()
        for p in actor.parameters():
            p.requires_grad_(False)
        return cls(actor, model.clamped_log_std().detach().clone())

    @classmethod
    def from_state(cls, model, state: dict) -> "Reference":
        ref = cls.snapshot(model)
        ref.actor.load_state_dict(state["actor"])
        ref.log_std = state["log_std"].clone()
        return ref

    def state_dict(self) -> dict:
        return {"actor": self.actor.state_dict(), "log_std": self.log_std}

    def means(self, x, autocast, chunk: int = 8192):
        """Reference means ``(M, 2)`` of prepared inputs ``x``."""
        import torch

        outs = []
        with torch.no_grad(), autocast():
            for s in range(0, x.shape[0], chunk):
                outs.append(self.actor.prepared(x[s:s + chunk]).float())
        return torch.cat(outs) if outs else torch.zeros((0, 2))


def make_batch(buf, gae, ret_norm, ref: Optional[Reference], autocast, flat):
    """The valid samples of ``buf`` as an :class:`~escort_agent.updates.Batch` (value targets
    normalised when the critic learns normalised returns; reference means when ``ref``).
    When every row is valid (a fixed team fills every slot) the tensors are views, not copies."""
    from .updates import Batch

    f = flat(buf)
    valid = f["valid"]
    if bool(valid.all()):
        def take(v):
            return v
    else:
        idx = valid.nonzero().squeeze(-1)

        def take(v):
            return v[idx]
    ret, val = take(gae.returns.reshape(-1)), take(f["values"])
    if ret_norm is not None:
        ret_norm.update(ret)
        ret, val = ret_norm.normalize(ret).float(), ret_norm.normalize(val).float()
    x = take(f["inputs"])
    return Batch(inputs=x, actions=take(f["actions"]), logp=take(f["logp"]),
                 advantages=take(gae.advantages.reshape(-1)), value_targets=ret, old_values=val,
                 extra=None if f["extra"] is None else take(f["extra"]),
                 ref_mean=None if ref is None else ref.means(x, autocast),
                 teacher_actions=None if f["labels"] is None else take(f["labels"]))


def evaluate(model, sim: SimConfig, tc: TrainConfig, autocast) -> dict:
    """Held-out episodes (``eval_seed``) with the current deterministic actor."""
    import torch

    from escort_sim.evaluation import run_episodes
    from escort_sim.metrics import summarize

    from .policy import TorchPolicyController

    class _Eager:  # the current weights behind the Controller protocol
        obs_shape = model.obs_shape

        def act(self, o: np.ndarray) -> np.ndarray:
            with torch.no_grad(), autocast():
                return model.act_deterministic(torch.from_numpy(o)).float().numpy()

    eval_cfg = with_overrides(sim, {"escorts.count_min": 0, "escorts.churn_prob": 0.0}) \
        if sim.escorts.count_min > 0 else sim
    recs = run_episodes(eval_cfg, TorchPolicyController(_Eager()), tc.eval_episodes, tc.eval_seed,
                        num_envs=min(100, tc.eval_episodes), progress=False)
    return summarize(recs)


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
