"""``TrainConfig`` (the ``train.*`` keys of ``escort-train``) and the sample-count schedules.

Training runs in up to three phases, by samples (environment steps x active escorts):

``distill``        ``[0, D)``, ``D = distill_steps`` (only with a teacher): DAgger.
``critic_warmup``  ``[D, D + W)``, ``W = critic_warmup_steps``: PPO rollouts of the student's own
                   stochastic policy, critic-only updates (the actor's learning rate is 0). After
                   DAgger the critic has learned the *teacher's* returns; this re-fits it on the
                   student's before its advantages move the actor.
``ppo``            ``[D + W, total_steps)``: PPO; the actor's learning rate ramps up linearly over
                   ``actor_lr_warmup_steps``, and a KL penalty toward the policy at the start of
                   the warm-up (the distilled clone) decays linearly from ``ref_kl_coef`` to 0 over
                   ``ref_kl_anneal_steps`` (0 = constant).
Both learning rates also anneal linearly (``anneal_lr``; floor 5%) over ``lr_anneal_steps`` samples
(0 = the whole run, ``total_steps``): a horizon longer than the run keeps the rate near ``lr`` to the end.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import NamedTuple

from escort_sim.config import ConfigError

from .precision import native_bf16

MAX_NOISE_BETA = 2.0
"""Largest exponent of ``train.noise_beta`` (red noise; 0 = white)."""

PHASES = ("distill", "critic_warmup", "ppo")
LR_FLOOR = 0.05


class CurriculumStage(NamedTuple):
    """Train with ``obstacles`` obstacles while the sample count is below ``until``."""

    obstacles: int
    until: int


def parse_curriculum(text: str) -> tuple[CurriculumStage, ...]:
    """``"10:1000000,30:2000000"`` -> stages; ``""`` -> ``()``. Raises ConfigError naming the
    key, the value and what is expected (counts >= 0, sample bounds >= 1 and increasing)."""
    if not text.strip():
        return ()
    expected = ("comma-separated COUNT:UNTIL stages, e.g. '10:1000000,30:2000000' (obstacle counts >= 0, "
                "sample bounds >= 1 and increasing)")
    stages = []
    for part in text.split(","):
        count, sep, until = part.strip().partition(":")
        try:
            stage = CurriculumStage(int(count), int(float(until)))
        except (ValueError, OverflowError):  # not numbers; inf
            stage = None
        if (not sep or stage is None or stage.obstacles < 0 or stage.until < 1
                or (stages and stage.until <= stages[-1].until)):
            raise ConfigError(f"train.obstacle_curriculum={text!r} is invalid: expected {expected}")
        stages.append(stage)
    return tuple(stages)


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
    lr_anneal_steps: int = 0
    """Samples over which both learning rates fall linearly to the 5% floor (0 = ``total_steps``).
    The shipped fine-tune anneals over 12 M samples and stops at 3 M (docs/training.md)."""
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
    noise_beta: float = 0.0
    """Exploration noise of PPO's rollouts: 0 = white (independent every step, the paper's PPO),
    up to 2: power-law noise correlated in time, spectrum 1 / f^beta (1 = pink), each sample still
    N(0, 1) so the stored log-probs stay the Gaussian's (:mod:`escort_agent.noise`)."""
    bf16: bool = field(default_factory=native_bf16)
    """bf16 autocast for the network trunk; heads and optimizer state stay fp32. Default: on where
    the CPU computes bf16 natively (AMX or AVX512-BF16, :mod:`escort_agent.precision`), off
    elsewhere (torch's fallback is ~10x slower than fp32 there)."""
    seed: int = 1000
    eval_every: int = 200_000
    """Samples between held-out evaluations (0 = only at the end)."""
    eval_episodes: int = 100
    eval_seed: int = 1
    """Held-out episodes use this base seed; training episodes use ``seed`` (disjoint streams)."""
    keep_exports: bool = False
    """Also keep every evaluation's export as ``exports/policy_<samples>.pt`` (with its critic), so a
    checkpoint can be chosen afterwards on more episodes (``bench/select_checkpoint.py``)."""
    threads: int = 2
    teacher: str = "interceptor"
    """Privileged controller distilled into the policy before PPO ('' = PPO from scratch)."""
    distill_steps: int = 1_500_000
    """Samples of DAgger distillation (counted in total_steps)."""
    distill_beta_frac: float = 0.5
    """The teacher's share of executed actions decays 1 -> 0 over this fraction of distill_steps."""
    finetune_log_std: float = -1.2
    """Policy log std (m/s) when the actor starts learning from reward after distillation or
    from an ``init`` checkpoint (exp(-1.2) = 0.3 m/s)."""
    norm_value: bool = False
    """Train the critic on returns normalised by running statistics (RunningNorm); values are
    denormalised before GAE."""
    critic_warmup_steps: int = 0
    """Samples of critic-only updates (actor frozen) before PPO moves the actor."""
    actor_lr_warmup_steps: int = 0
    """Samples over which the actor's learning rate ramps from 0 to ``lr`` after the warm-up."""
    ref_kl_coef: float = 0.0
    """Weight of the KL penalty toward the policy as it was when reward learning started."""
    ref_kl_anneal_steps: int = 0
    """Samples over which ``ref_kl_coef`` decays linearly to 0 (0 = constant)."""
    kickstart: str = ""
    """Kickstarting (Schmitt et al. 2018): during PPO, also pull the actor's mean toward this
    privileged controller's action at every visited state (a DAgger label), with weight
    ``kickstart_coef`` annealed to 0 over ``kickstart_anneal_steps``. '' = off."""
    kickstart_coef: float = 0.0
    """Weight of the kickstart term, mean squared action error in (m/s)^2."""
    kickstart_anneal_steps: int = 0
    """Samples over which ``kickstart_coef`` decays linearly to 0 once PPO moves the actor (0 = constant)."""
    separate_critic: bool = False
    """Compact net: the critic gets its own LiDAR trunk (started as a copy of the actor's when
    fine-tuning a shared-trunk checkpoint)."""
    canonical: bool = False
    """Compact net: read every observation in the payload's frame (the scans rotated so that the
    payload's bearing is sector 0; the mean action rotated back), so the policy is equivariant
    to rotations of the world by whole sectors (escort_agent.model.CompactEncoder.canonicalize).
    Same observation, action and exported interface."""
    central_critic: bool = False
    """MAPPO-style critic: also sees privileged global state (escort_sim.privileged), training only."""
    init: str = ""
    """Checkpoint to start from (fine-tuning): weights are copied where they fit
    (escort_agent.warm_start.load_weights_from); optimizer and counters start fresh."""
    obstacle_curriculum: str = ""
    """Obstacle-density curriculum, ``"COUNT:UNTIL,..."``: roll out with COUNT obstacles while the
    sample count is below UNTIL, then the next stage; after the last, the sim's ``obstacles.count``.
    Held-out evaluations always use the sim's count. '' = off (local rollouts only, not ``--ray``)."""
    max_wall_s: float = 0.0
    """Stop after this much wall time (0 = no limit): for equal-wall-time comparisons. It counts
    the run's whole wall time, across ``--resume``: to give a resumed run another hour, add 3600
    to the wall time it had (``--set train.max_wall_s=...``)."""
    ray_workers: int = 2
    """Rollout actors with ``escort-train --ray`` (each owns num_envs / ray_workers envs)."""

    def __post_init__(self) -> None:
        checks = [
            (self.total_steps >= 1, "total_steps", "an integer >= 1"),
            (self.arch in ("compact", "paper"), "arch", "'compact' or 'paper'"),
            (self.num_envs >= 1, "num_envs", ">= 1"), (self.rollout_steps >= 1, "rollout_steps", ">= 1"),
            (self.epochs >= 1, "epochs", ">= 1"), (self.minibatch_size >= 1, "minibatch_size", ">= 1"),
            (self.lr > 0, "lr", "> 0"), (self.lr_anneal_steps >= 0, "lr_anneal_steps", ">= 0 (0 = total_steps)"),
            (0 < self.gamma <= 1, "gamma", "in (0, 1]"),
            (0 <= self.gae_lambda <= 1, "gae_lambda", "in [0, 1]"), (self.clip_coef > 0, "clip_coef", "> 0"),
            (self.max_grad_norm > 0, "max_grad_norm", "> 0"), (self.eval_episodes >= 1, "eval_episodes", ">= 1"),
            (self.seed != self.eval_seed, "eval_seed", "different from seed (held-out episodes)"),
            (self.threads >= 1, "threads", ">= 1"),
            (self.teacher in ("", "interceptor", "static", "goal"), "teacher",
             "'', 'interceptor', 'static' or 'goal' (the payload's teacher)"),
            (self.distill_steps >= 0, "distill_steps", ">= 0"),
            (0 < self.distill_beta_frac <= 1, "distill_beta_frac", "in (0, 1]"),
            (self.critic_warmup_steps >= 0, "critic_warmup_steps", ">= 0"),
            (self.actor_lr_warmup_steps >= 0, "actor_lr_warmup_steps", ">= 0"),
            (self.ref_kl_coef >= 0, "ref_kl_coef", ">= 0"),
            (self.ref_kl_anneal_steps >= 0, "ref_kl_anneal_steps", ">= 0"),
            (self.kickstart in ("", "interceptor", "static"), "kickstart",
             "'', 'interceptor' or 'static' (an escort teacher)"),
            (self.kickstart_coef >= 0 and (self.kickstart_coef > 0) == bool(self.kickstart), "kickstart_coef",
             "> 0 with train.kickstart, 0 without"),
            (self.kickstart_anneal_steps >= 0, "kickstart_anneal_steps", ">= 0"),
            (not (self.separate_critic and self.arch == "paper"), "separate_critic",
             "false with arch='paper' (its critic is always separate)"),
            (not (self.canonical and self.arch == "paper"), "canonical", "false with arch='paper'"),
            (self.max_wall_s >= 0, "max_wall_s", ">= 0"),
            (0 <= self.noise_beta <= MAX_NOISE_BETA, "noise_beta", f"in [0, {MAX_NOISE_BETA}] (0 = white noise)"),
            (1 <= self.ray_workers <= self.num_envs, "ray_workers", "1 .. num_envs"),
        ]
        for ok, key, expected in checks:
            if not ok:
                raise ConfigError(f"train.{key}={getattr(self, key)!r} is invalid: expected {expected}")
        parse_curriculum(self.obstacle_curriculum)

    @property
    def curriculum(self) -> tuple[CurriculumStage, ...]:
        return parse_curriculum(self.obstacle_curriculum)

    def obstacles_at(self, step: int, final: int) -> int:
        """Obstacles of the rollouts starting at sample ``step``; ``final`` (the sim's count) after
        the curriculum's last stage, or always without one."""
        for stage in self.curriculum:
            if step < stage.until:
                return stage.obstacles
        return final

    # ------------------------------------------------------------------ schedules
    @property
    def distill_end(self) -> int:
        return self.distill_steps if self.teacher else 0

    @property
    def warmup_end(self) -> int:
        return self.distill_end + self.critic_warmup_steps

    def phase(self, step: int) -> str:
        """The phase that the rollout starting at sample ``step`` belongs to."""
        if step < self.distill_end:
            return "distill"
        if step < self.warmup_end:
            return "critic_warmup"
        return "ppo"

    def lr_factors(self, step: int) -> tuple[float, float]:
        """``(actor, critic)`` multipliers of ``lr`` at sample ``step``."""
        horizon = self.lr_anneal_steps or self.total_steps
        anneal = max(LR_FLOOR, 1.0 - step / horizon) if self.anneal_lr else 1.0
        ph = self.phase(step)
        if ph == "critic_warmup":
            return 0.0, anneal
        if ph == "ppo" and self.actor_lr_warmup_steps:
            ramp = min(1.0, (step - self.warmup_end) / self.actor_lr_warmup_steps)
            return anneal * ramp, anneal
        return anneal, anneal

    def ref_kl(self, step: int) -> float:
        """The KL penalty's weight at sample ``step`` (0 outside the ``ppo`` phase)."""
        if self.ref_kl_coef == 0 or self.phase(step) != "ppo":
            return 0.0
        if not self.ref_kl_anneal_steps:
            return self.ref_kl_coef
        return self.ref_kl_coef * max(0.0, 1.0 - (step - self.warmup_end) / self.ref_kl_anneal_steps)

    def kick(self, step: int) -> float:
        """The kickstart term's weight at sample ``step`` (0 outside the ``ppo`` phase)."""
        if not self.kickstart or self.phase(step) != "ppo":
            return 0.0
        if not self.kickstart_anneal_steps:
            return self.kickstart_coef
        return self.kickstart_coef * max(0.0, 1.0 - (step - self.warmup_end) / self.kickstart_anneal_steps)

    def dagger_beta(self, step: int) -> float:
        """Probability of executing the teacher's action during distillation."""
        return max(0.0, 1.0 - step / (self.distill_beta_frac * max(1, self.distill_steps)))
