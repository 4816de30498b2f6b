"""``escort-train``: shared-parameter PPO/GAE for escort teams (CleanRL-style, top to bottom).

One policy is shared by every escort: escort slots are flattened into the batch, each gets the
team reward, and rows end where an escort leaves (bootstrapped) or its episode ends.

    escort-train --escorts 3 --obstacles 50 --total-steps 2000000 --out runs/e3
    escort-train --escorts 1-6 --obstacles 50 --total-steps 3000000 --out runs/var
    escort-train --out runs/e3 --resume

Outputs in ``--out``: ``config.json`` (resolved sim + train config), TensorBoard logs,
``checkpoint.pt`` (for ``--resume``), ``evals.jsonl`` (held-out evaluations), ``policy.pt``
(TorchScript export, also written at every evaluation as ``policy_latest.pt``, and as
``policy_best.pt`` whenever the held-out success rate is the best so far).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import os
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from escort_sim.config import ConfigError, SimConfig, from_dict, parse_set_args, to_dict, with_overrides

EXIT_BAD_INPUT = 2


@dataclass(frozen=True)
class TrainConfig:
    total_steps: int = 2_000_000
    """Environment steps x active escorts (samples) to train for."""
    arch: str = "compact"
    num_envs: int = 64
    rollout_steps: int = 64
    epochs: int = 4
    minibatch_size: int = 2048
    lr: float = 3e-4
    anneal_lr: bool = True
    gamma: float = 0.99
    gae_lambda: float = 0.95
    clip_coef: float = 0.2
    clip_vloss: bool = True
    ent_coef: float = 0.0
    vf_coef: float = 0.5
    max_grad_norm: float = 0.5
    target_kl: float = 0.05
    """Stop an update's epochs early once approx KL exceeds this (0 = never)."""
    log_std_init: float = 0.0
    bf16: bool = True
    """bf16 autocast for the network (AMX on this CPU); the optimizer state stays fp32."""
    seed: int = 1000
    eval_every: int = 200_000
    """Samples between held-out evaluations (0 = only at the end)."""
    eval_episodes: int = 100
    eval_seed: int = 1
    """Held-out episodes use this base seed; training episodes use ``seed`` (disjoint streams)."""
    threads: int = 2
    teacher: str = "interceptor"
    """Privileged controller distilled into the policy before PPO ('' = PPO from scratch)."""
    distill_steps: int = 1_500_000
    """Samples of DAgger distillation (counted in total_steps)."""
    distill_beta_frac: float = 0.5
    """The teacher's share of executed actions decays 1 -> 0 over this fraction of distill_steps."""
    finetune_log_std: float = -1.2
    """Policy log std (m/s) when PPO takes over from distillation (exp(-1.2) = 0.3 m/s)."""
    norm_value: bool = False
    """Train the critic on returns normalised by running statistics (RunningNorm); values are
    denormalised before GAE. Off by default: the shipped policies were trained without it."""
    max_wall_s: float = 0.0
    """Stop after this much wall time (0 = no limit): for equal-wall-time comparisons."""

    def __post_init__(self) -> None:
        checks = [
            (self.total_steps >= 1, "total_steps", "an integer >= 1"),
            (self.arch in ("compact", "paper"), "arch", "'compact' or 'paper'"),
            (self.num_envs >= 1, "num_envs", ">= 1"), (self.rollout_steps >= 1, "rollout_steps", ">= 1"),
            (self.epochs >= 1, "epochs", ">= 1"), (self.minibatch_size >= 1, "minibatch_size", ">= 1"),
            (self.lr > 0, "lr", "> 0"), (0 < self.gamma <= 1, "gamma", "in (0, 1]"),
            (0 <= self.gae_lambda <= 1, "gae_lambda", "in [0, 1]"), (self.clip_coef > 0, "clip_coef", "> 0"),
            (self.max_grad_norm > 0, "max_grad_norm", "> 0"), (self.eval_episodes >= 1, "eval_episodes", ">= 1"),
            (self.seed != self.eval_seed, "eval_seed", "different from seed (held-out episodes)"),
            (self.threads >= 1, "threads", ">= 1"),
            (self.teacher in ("", "interceptor", "static"), "teacher", "'', 'interceptor' or 'static'"),
            (self.distill_steps >= 0, "distill_steps", ">= 0"),
            (0 < self.distill_beta_frac <= 1, "distill_beta_frac", "in (0, 1]"),
        ]
        for ok, key, expected in checks:
            if not ok:
                raise ConfigError(f"train.{key}={getattr(self, key)!r} is invalid: expected {expected}")


def team_overrides(spec: str) -> dict[str, object]:
    """``"3"`` -> a fixed team of 3; ``"1-6"`` -> a random team size per episode with churn."""
    try:
        if "-" in spec:
            lo, hi = (int(x) for x in spec.split("-", 1))
            if not 1 <= lo <= hi:
                raise ValueError
            return {"escorts.count": hi, "escorts.count_min": lo, "escorts.max_count": hi,
                    "escorts.churn_prob": 0.005}
        k = int(spec)
        if k < 1:
            raise ValueError
        return {"escorts.count": k, "escorts.count_min": 0, "escorts.max_count": k}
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
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="override a sim key (obstacles.count=30) or a train key (train.lr=1e-4)")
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
    train = with_overrides(TrainConfig(), tflags)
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
    except (ConfigError, ValueError, OSError, KeyError) as exc:
        print(f"escort-train: error: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    result = train_ppo(sim, train, out, resume=args.resume, progress=not args.no_progress)
    print(json.dumps(result))
    return 0


# --------------------------------------------------------------------------- training loop

def train_ppo(sim: SimConfig, tc: TrainConfig, out: Path, *, resume: bool = False,
              progress: bool = True) -> dict:
    """Train; returns a summary dict (final held-out evaluation included)."""
    import numba
    import torch

    from escort_sim.env import EscortEnv
    from escort_sim.evaluation import run_episodes
    from escort_sim.metrics import summarize

    from .export import export_policy
    from .model import build_model, clip_norm
    from .ppo import RunningNorm, compute_gae, explained_variance, ppo_loss

    torch.set_num_threads(tc.threads)
    numba.set_num_threads(min(tc.threads, numba.config.NUMBA_NUM_THREADS))
    out.mkdir(parents=True, exist_ok=True)
    (out / "config.json").write_text(json.dumps({"sim": to_dict(sim), "train": dataclasses.asdict(tc)}, indent=2))
    torch.manual_seed(tc.seed)
    gen = torch.Generator().manual_seed(tc.seed)

    model = build_model(tc.arch, cfg=sim, log_std_init=tc.log_std_init)
    opt = torch.optim.Adam(model.parameters(), lr=tc.lr, eps=1e-5)
    B, E = tc.num_envs, sim.escorts.max_count
    H, C = sim.lidar.history, 3 * sim.lidar.n_beams
    T = tc.rollout_steps
    N = B * E
    global_step, start_update, wall_offset = 0, 0, 0.0
    evals: list[dict] = []
    ret_norm = RunningNorm() if tc.norm_value else None

    def to_real(v: torch.Tensor) -> torch.Tensor:
        """Critic output -> return units (identity unless norm_value)."""
        return v if ret_norm is None else ret_norm.denormalize(v)
    if resume:
        state = torch.load(out / "checkpoint.pt", weights_only=False)
        model.load_state_dict(state["model"])
        opt.load_state_dict(state["opt"])
        global_step, start_update = state["global_step"], state["update"]
        wall_offset = state.get("wall", 0.0)
        gen.set_state(state["gen"])
        evals = state.get("evals", [])
        if ret_norm is not None and state.get("ret_norm") is not None:
            ret_norm.load_state_dict(state["ret_norm"])
    # a resumed run continues the episode stream where it stopped (seed offset by the update)
    env = EscortEnv(sim, B, seed=tc.seed + 7919 * start_update)
    obs_np = env.reset()

    writer = None
    try:
        from torch.utils.tensorboard import SummaryWriter

        writer = SummaryWriter(str(out / "tb"))
    except Exception as exc:  # pragma: no cover - tensorboard missing
        print(f"escort-train: TensorBoard logging disabled ({exc})", file=sys.stderr)

    obs_buf = torch.zeros((T, N, H, C))
    act_buf = torch.zeros((T, N, 2))
    logp_buf = torch.zeros((T, N))
    val_buf = torch.zeros((T, N))
    nextval_buf = torch.zeros((T, N))
    rew_buf = torch.zeros((T, N))
    valid_buf = torch.zeros((T, N), dtype=torch.bool)
    done_buf = torch.zeros((T, N), dtype=torch.bool)
    trunc_buf = torch.zeros((T, N), dtype=torch.bool)

    def autocast():
        return torch.autocast("cpu", dtype=torch.bfloat16, enabled=tc.bf16)

    def policy_step(flat_obs: torch.Tensor, mask: torch.Tensor):
        idx = mask.nonzero().squeeze(-1)
        act = torch.zeros((N, 2))
        logp = torch.zeros(N)
        val = torch.zeros(N)
        if idx.numel():
            with torch.no_grad(), autocast():
                a, lp, _, v = model.get_action_and_value(flat_obs[idx], generator=gen)
            act[idx], logp[idx], val[idx] = a.float(), lp.float(), to_real(v.float())
        return act, act, logp, val

    def values_of(flat_obs: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
        out_v = torch.zeros(N)
        idx = mask.nonzero().squeeze(-1)
        if idx.numel():
            with torch.no_grad(), autocast():
                out_v[idx] = to_real(model.value(flat_obs[idx]).float())
        return out_v

    def evaluate() -> dict:
        from .policy import TorchPolicyController

        class _Eager:  # the current weights behind the Controller protocol
            obs_shape = (H, C)

            def act(self, o: np.ndarray) -> np.ndarray:
                with torch.no_grad(), autocast():
                    return model.act_deterministic(torch.from_numpy(o)).float().numpy()

        ctrl = TorchPolicyController(_Eager())
        eval_cfg = with_overrides(sim, {"escorts.count_min": 0, "escorts.churn_prob": 0.0}) \
            if sim.escorts.count_min > 0 else sim
        recs = run_episodes(eval_cfg, ctrl, tc.eval_episodes, tc.eval_seed, num_envs=min(100, tc.eval_episodes),
                            progress=False)
        return summarize(recs)


    def rollout(choose):
        """Collect T steps into the buffers; ``choose(obs (N,H,C), mask (N,))`` returns
        (executed actions (N,2), stored actions (N,2), logp (N,), value (N,)). Returns GAE."""
        nonlocal obs_np, global_step, recent
        obs_t = torch.from_numpy(obs_np.reshape(N, H, C))
        mask_t = torch.from_numpy(env.active.reshape(N).copy())
        for t in range(T):
            obs_buf[t].copy_(obs_t)
            valid_buf[t] = mask_t
            execd, stored, logp, val = choose(obs_buf[t], mask_t)
            act_buf[t], logp_buf[t], val_buf[t] = stored, logp, val
            obs_np, rew, term, trunc, info = env.step(execd.numpy().reshape(B, E, 2))
            rew_buf[t] = torch.from_numpy(np.repeat(rew, E))
            done_env = torch.from_numpy(np.repeat(term, E))
            trunc_env = torch.from_numpy(np.repeat(trunc, E))
            left = torch.from_numpy(info["left"].reshape(N).copy())
            done_buf[t] = mask_t & done_env
            trunc_buf[t] = mask_t & (trunc_env | left)
            # rows that end without termination (time limit, escort left) bootstrap from V(final obs)
            boot = trunc_buf[t]
            nv = torch.zeros(N)
            if boot.any():
                final = torch.from_numpy(info["final_obs"].reshape(N, H, C))
                nv = torch.where(boot, values_of(final, boot), nv)
            nextval_buf[t] = nv
            if t > 0:
                cont_prev = valid_buf[t - 1] & ~done_buf[t - 1] & ~trunc_buf[t - 1]
                nextval_buf[t - 1] = torch.where(cont_prev, val_buf[t], nextval_buf[t - 1])
            global_step += int(mask_t.sum())
            recent.extend(info["episodes"])
            obs_t = torch.from_numpy(obs_np.reshape(N, H, C))
            mask_t = torch.from_numpy(env.active.reshape(N).copy())
        last_v = values_of(obs_t, mask_t)
        cont_last = valid_buf[T - 1] & ~done_buf[T - 1] & ~trunc_buf[T - 1]
        nextval_buf[T - 1] = torch.where(cont_last, last_v, nextval_buf[T - 1])
        return compute_gae(rew_buf, val_buf, nextval_buf, done_buf, trunc_buf, tc.gamma, tc.gae_lambda,
                           valid=valid_buf)

    teacher = None
    if tc.teacher:
        from escort_sim.baselines import Interceptor, StaticFormation

        teacher = Interceptor() if tc.teacher == "interceptor" else StaticFormation()

    def teacher_step(flat_obs: torch.Tensor, mask: torch.Tensor, beta: float):
        """DAgger: execute the teacher's action with probability beta, else the student's mean;
        the stored label is always the teacher's action at the visited state."""
        label = torch.from_numpy(teacher(obs_np, env).reshape(N, 2))
        idx = mask.nonzero().squeeze(-1)
        student = torch.zeros((N, 2))
        val = torch.zeros(N)
        if idx.numel():
            with torch.no_grad(), autocast():
                mean, _, v = model(flat_obs[idx])
            student[idx], val[idx] = clip_norm(mean.float(), sim.escorts.max_speed), to_real(v.float())
        use_teacher = (torch.rand(N, generator=gen) < beta)[:, None]
        return torch.where(use_teacher, label, student), label, torch.zeros(N), val

    samples_per_update_est = max(1, T * B * max(1, sim.escorts.count))
    num_updates = max(1, math.ceil(tc.total_steps / samples_per_update_est))
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=tc.total_steps, initial=min(global_step, tc.total_steps), unit="smp",
                   desc="escort-train", file=sys.stderr, dynamic_ncols=True)
    recent: list = []
    next_eval = (global_step // tc.eval_every + 1) * tc.eval_every if tc.eval_every else None
    t_start = time.perf_counter() - wall_offset
    update = start_update
    last_stats: dict = {}
    was_distilling = teacher is not None and global_step < tc.distill_steps
    while global_step < tc.total_steps:
        if tc.max_wall_s and time.perf_counter() - t_start >= tc.max_wall_s:
            break
        distilling = teacher is not None and global_step < tc.distill_steps
        if was_distilling and not distilling:
            with torch.no_grad():  # PPO takes over: start exploring narrowly around the clone
                model.log_std.fill_(tc.finetune_log_std)
        was_distilling = distilling
        if tc.anneal_lr:
            frac = max(0.0, 1.0 - global_step / tc.total_steps)
            opt.param_groups[0]["lr"] = tc.lr * max(frac, 0.05)
        t_roll = time.perf_counter()
        if distilling:
            beta = max(0.0, 1.0 - global_step / (tc.distill_beta_frac * tc.distill_steps))
            adv, ret = rollout(lambda o, m: teacher_step(o, m, beta))
        else:
            adv, ret = rollout(policy_step)
        t_learn = time.perf_counter()
        # ---------------------------------------------------------------- update
        idx_all = valid_buf.reshape(-1).nonzero().squeeze(-1)
        b_obs = obs_buf.reshape(T * N, H, C)
        b_act, b_logp = act_buf.reshape(-1, 2), logp_buf.reshape(-1)
        b_adv, b_ret, b_val = adv.reshape(-1), ret.reshape(-1), val_buf.reshape(-1)
        if ret_norm is not None:  # the critic learns normalised returns
            ret_norm.update(b_ret[idx_all])
            v_ret, v_old = ret_norm.normalize(b_ret).float(), ret_norm.normalize(b_val).float()
        else:
            v_ret, v_old = b_ret, b_val
        n_samples = idx_all.numel()
        mb = min(tc.minibatch_size, max(1, n_samples))
        stats_acc: dict[str, float] = {}
        n_mb = 0
        stop = False
        for _epoch in range(tc.epochs):
            perm = idx_all[torch.randperm(n_samples, generator=gen)]
            for s in range(0, n_samples, mb):
                mbi = perm[s:s + mb]
                if distilling:  # behaviour cloning of the teacher's labels + value regression
                    with autocast():
                        mean, _, newv = model(b_obs[mbi])
                    bc = torch.nn.functional.mse_loss(mean.float(), b_act[mbi])
                    v_loss = 0.5 * torch.nn.functional.mse_loss(newv.float(), v_ret[mbi])
                    loss = bc + tc.vf_coef * v_loss
                    st = {"bc_loss": float(bc.detach()), "v_loss": float(v_loss.detach()), "approx_kl": 0.0}
                else:
                    with autocast():
                        _, newlogp, entropy, newv = model.get_action_and_value(b_obs[mbi], b_act[mbi])
                    loss, st = ppo_loss(newlogp.float(), b_logp[mbi], b_adv[mbi], newv.float(), v_old[mbi],
                                        v_ret[mbi], entropy.float(), clip_coef=tc.clip_coef, vf_coef=tc.vf_coef,
                                        ent_coef=tc.ent_coef, clip_vloss=tc.clip_vloss)
                opt.zero_grad(set_to_none=True)
                loss.backward()
                torch.nn.utils.clip_grad_norm_(model.parameters(), tc.max_grad_norm)
                opt.step()
                for k, v in st.items():
                    stats_acc[k] = stats_acc.get(k, 0.0) + float(v)
                n_mb += 1
                if not distilling and tc.target_kl and st["approx_kl"] > tc.target_kl:
                    stop = True
                    break
            if stop:
                break
        update += 1
        t_end = time.perf_counter()
        last_stats = {k: v / max(1, n_mb) for k, v in stats_acc.items()}
        last_stats["explained_variance"] = explained_variance(b_val[idx_all], b_ret[idx_all])
        last_stats["distilling"] = float(distilling)
        sps = n_samples / max(1e-9, t_end - t_roll)
        window = recent[-200:]
        succ = float(np.mean([r.success for r in window])) if window else float("nan")
        if writer is not None:
            for k, v in last_stats.items():
                writer.add_scalar(f"loss/{k}", v, global_step)
            writer.add_scalar("perf/sps", sps, global_step)
            writer.add_scalar("perf/rollout_s", t_learn - t_roll, global_step)
            writer.add_scalar("perf/learn_s", t_end - t_learn, global_step)
            writer.add_scalar("policy/log_std", float(model.clamped_log_std().detach().mean()), global_step)
            if window:
                writer.add_scalar("train/success", succ, global_step)
                writer.add_scalar("train/return", float(np.mean([r.return_ for r in window])), global_step)
                writer.add_scalar("train/breach_time", float(np.mean([r.breach_time for r in window])), global_step)
                writer.add_scalar("train/length", float(np.mean([r.length for r in window])), global_step)
        recent = window
        if bar is not None:
            bar.update(min(global_step, tc.total_steps) - bar.n)
            bar.set_postfix(sps=f"{sps:.0f}", success=f"{succ:.2f}", ev=f"{last_stats['explained_variance']:.2f}")
        if next_eval is not None and global_step >= next_eval:
            next_eval += tc.eval_every
            evals.append(_record_eval(evaluate(), global_step, time.perf_counter() - t_start, out, writer))
            export_policy(model, out / "policy_latest.pt", cfg=sim, arch=tc.arch, trained=True,
                          train_steps=global_step)
            if evals[-1]["success_rate"] >= max(e["success_rate"] for e in evals):
                # chosen on the held-out eval seed: report final numbers on yet another seed
                export_policy(model, out / "policy_best.pt", cfg=sim, arch=tc.arch, trained=True,
                              train_steps=global_step, extra={"selected_on_eval_seed": tc.eval_seed})
            _checkpoint(out, model, opt, global_step, update, gen, time.perf_counter() - t_start, evals, ret_norm)
    if bar is not None:
        bar.close()
    final = _record_eval(evaluate(), global_step, time.perf_counter() - t_start, out, writer)
    evals.append(final)
    _checkpoint(out, model, opt, global_step, update, gen, time.perf_counter() - t_start, evals, ret_norm)
    export_policy(model, out / "policy.pt", cfg=sim, arch=tc.arch, trained=True, train_steps=global_step,
                  extra={"final_eval": {k: final[k] for k in ("success_rate", "success_ci95", "breach_time_mean")}})
    if writer is not None:
        writer.close()
    return {"out": str(out), "samples": global_step, "updates": update, "wall_s": round(time.perf_counter() - t_start, 1),
            "final_eval": final, "last_stats": last_stats}


def _record_eval(stats: dict, step: int, wall: float, out: Path, writer) -> dict:
    row = {"samples": step, "wall_s": round(wall, 1), **{k: stats[k] for k in (
        "success_rate", "success_ci95", "breach_time_mean", "collision_rate", "timeout_rate", "episodes",
        "return_mean")}}
    with open(out / "evals.jsonl", "a", encoding="utf-8") as fh:
        fh.write(json.dumps(row) + "\n")
    if writer is not None:
        writer.add_scalar("eval/success", stats["success_rate"], step)
        writer.add_scalar("eval/breach_time", stats["breach_time_mean"], step)
        writer.add_scalar("eval/wall_s", wall, step)
    print(f"escort-train: eval @ {step} samples, {wall:.0f} s: success {stats['success_rate']:.3f} "
          f"breach {stats['breach_time_mean']:.1f}%", file=sys.stderr)
    return row


def _checkpoint(out: Path, model, opt, step: int, update: int, gen, wall: float, evals: list,
                ret_norm=None) -> None:
    import torch

    tmp = out / "checkpoint.pt.tmp"
    torch.save({"model": model.state_dict(), "opt": opt.state_dict(), "global_step": step, "update": update,
                "gen": gen.get_state(), "wall": wall, "evals": evals,
                "ret_norm": None if ret_norm is None else ret_norm.state_dict()}, tmp)
    os.replace(tmp, out / "checkpoint.pt")


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
