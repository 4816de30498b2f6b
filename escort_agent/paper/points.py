"""One experiment point = one call of escort-eval's evaluation path, cached as one JSON file.

An :class:`EvalPoint` is a controller, a team size, config overrides, an episode count and a
seed (plus, for the loss/gain experiment, a team schedule and a per-step reward trace). It
runs through :func:`escort_sim.evaluation.run_episodes` -- the loop behind ``escort-eval`` --
so a plain point gives exactly what ``escort-eval`` prints for the same arguments (the command
is stored with the result).

Its identity (:meth:`EvalPoint.spec`) includes the SHA-256 of the policy file, so a rerun after
a new policy ships recomputes the points that used the old one and skips the rest. Points of
different experiments with the same identity are the same file (run once).
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Optional

import numpy as np

from escort_sim.config import SimConfig
from escort_sim.eval_hooks import RewardTrace, StateTrace, TeamEvent, TeamSchedule
from escort_sim.metrics import summarize

from .models import MODELS, ModelSet

BASELINES = ("none", "static", "interceptor")
CACHE_FORMAT = 2
"""Bump when a result's layout changes: cached points of another format are rerun."""


SHORT_KEYS = {"obstacles.fluctuation_std": "fluct", "obstacles.potential_range": "sigma",
              "payload.transform_freq": "tf", "payload.transform": "transform", "payload.social_force": "sf"}


@dataclass(frozen=True)
class EvalPoint:
    controller: str
    """``none``, ``static``, ``interceptor`` or a policy name of :data:`escort_agent.paper.models.MODELS`."""
    escorts: int
    obstacles: int
    episodes: int
    seed: int
    overrides: tuple[tuple[str, Any], ...] = ()
    """Extra dotted config keys (sorted)."""
    events: tuple[TeamEvent, ...] = ()
    """Team changes at fixed steps (:class:`escort_sim.eval_hooks.TeamSchedule`)."""
    trace: bool = False
    """Also record, per step of the successful episodes, the cordon term of the reward and the
    formation's largest angular gap (:func:`escort_agent.paper.loss_gain.max_angular_gap`)."""
    kind: str = field(default="eval", init=False)

    @property
    def label(self) -> str:
        """Readable name, e.g. ``drl3_obs50_fluct0.447`` (cache file ``<label>-<hash>.json``)."""
        head = self.controller if self.controller in ("none", "payload") else f"{self.controller}{self.escorts}"
        if self.controller in MODELS and MODELS[self.controller].teams == (self.escorts,):
            head = self.controller
        parts = [head, f"obs{self.obstacles}"]
        for k, v in self.overrides:
            parts.append(f"{SHORT_KEYS.get(k, k.split('.')[-1])}{'' if v is True else v}")
        if self.events:
            parts.append("sched" + "-".join(f"{e.action[0]}{e.slot}@{e.step}" for e in self.events))
        if self.trace:
            parts.append("trace")
        return "_".join(parts)

    def needs(self) -> tuple[str, ...]:
        return (self.policy,) if self.policy else ()

    @property
    def policy(self) -> Optional[str]:
        return None if self.controller in BASELINES else self.controller

    @property
    def cost(self) -> int:
        return self.episodes

    def config(self) -> SimConfig:
        flags: dict[str, Any] = {"escorts.count": self.escorts, "escorts.count_min": 0,
                                 "escorts.churn_prob": 0.0, "obstacles.count": self.obstacles}
        if self.escorts > SimConfig().escorts.max_count:
            flags["escorts.max_count"] = self.escorts
        if self.controller == "payload":
            flags["payload.control"] = "policy"
        flags.update(dict(self.overrides))
        return SimConfig().replace(**flags)

    def spec(self, models: ModelSet) -> dict:
        """The identity of the result: :meth:`local_spec` plus the policy file's digest."""
        d = self.local_spec()
        if self.policy:
            d["policy_sha256"] = models.digest(self.policy)
        return d

    def local_spec(self) -> dict:
        return {"format": CACHE_FORMAT, "kind": self.kind, "controller": self.controller,
             "escorts": self.escorts, "obstacles": self.obstacles, "episodes": self.episodes,
             "seed": self.seed, "overrides": {k: v for k, v in self.overrides},
             "events": [[e.step, e.action, e.slot] for e in self.events], "trace": self.trace}

    def command(self, models: ModelSet) -> str:
        """The equivalent escort-eval command (team schedules and traces have none)."""
        ctrl = self.controller if self.controller in BASELINES else str(models.path(self.controller))
        if self.controller == "payload":
            ctrl = f"payload:{ctrl}"
        parts = ["escort-eval", "--controller", ctrl, "--escorts", str(self.escorts), "--obstacles",
                 str(self.obstacles), "--episodes", str(self.episodes), "--seed", str(self.seed)]
        for k, v in self.overrides:
            parts += ["--set", f"{k}={v}"]
        if self.events or self.trace:
            parts.append("# + team schedule / reward trace (escort_sim.eval_hooks), no CLI equivalent")
        return " ".join(parts)

    def run(self, models: ModelSet, on_episodes: Callable[[int], None] | None = None) -> dict:
        from escort_sim.evaluation import run_episodes

        cfg = self.config()
        ctrl = make_controller(self.controller, models)
        hooks: list = []
        if self.events:
            hooks.append(TeamSchedule(self.events))
        trace = gap = None
        if self.trace:
            from .loss_gain import max_angular_gap

            trace = RewardTrace(self.episodes, cfg.episode.max_steps)
            gap = StateTrace(self.episodes, cfg.episode.max_steps, max_angular_gap)
            hooks += [trace, gap]
        t0, c0 = time.perf_counter(), time.process_time()
        records = run_episodes(cfg, ctrl, self.episodes, self.seed, progress=False, hooks=hooks,
                               on_episodes=on_episodes)
        wall, cpu = time.perf_counter() - t0, time.process_time() - c0
        out = {"summary": summarize(records), "wall_s": round(wall, 2), "cpu_s": round(cpu, 2),
               "command": self.command(models),
               "episodes": [{"id": r.episode_id, "success": r.success, "outcome": r.outcome, "length": r.length,
                             "breach_time": round(r.breach_time, 4), "n_escorts": r.n_escorts} for r in records]}
        if self.trace:
            ok = [r.episode_id for r in records if r.success]
            T = cfg.steps_to_goal
            # a successful episode has no collision: reward - step - goal (last step) is exactly the
            # cordon term -c * sum(1 - d/S)
            cordon = trace.trace[ok, :T].astype(np.float64) - cfg.reward.step
            cordon[:, T - 1] -= cfg.reward.goal
            out["traces"] = {"cordon": trace_summary(cordon), "gap": trace_summary(gap.trace[ok, :T], digits=2)}
        return out


def trace_summary(x: np.ndarray, digits: int = 5) -> dict:
    """Per-step mean and standard error over runs ``x (n, T)``, and the runs themselves."""
    x = np.asarray(x, np.float64)
    n = x.shape[0]
    if n == 0:
        return {"n": 0, "mean": [], "sem": [], "runs": []}
    mean = np.nanmean(x, 0)
    sem = np.nanstd(x, 0, ddof=1) / math.sqrt(n) if n > 1 else np.zeros(x.shape[1])
    return {"n": n, "mean": np.round(mean, digits + 1).tolist(), "sem": np.round(sem, digits + 1).tolist(),
            "runs": np.round(x, digits).tolist()}


def make_controller(name: str, models: ModelSet):
    from escort_sim.baselines import Interceptor, NoEscorts, StaticFormation

    if name == "none":
        return NoEscorts()
    if name == "static":
        return StaticFormation()
    if name == "interceptor":
        return Interceptor()
    if name not in MODELS:
        raise ValueError(f"unknown controller {name!r}")
    from escort_agent.policy import TorchPolicyController

    return TorchPolicyController(models.load(name), chunk_size=4096)


# --------------------------------------------------------------------------- cache

def spec_hash(spec: dict) -> str:
    return hashlib.sha256(json.dumps(spec, sort_keys=True, separators=(",", ":")).encode()).hexdigest()[:10]


def task_id(task) -> str:
    """Identity of a task within one run, from what it is (not from the policy files)."""
    return f"{task.label}-{spec_hash(task.local_spec())}"


def cache_path(out_dir: Path, task) -> Path:
    """``DIR/points/<label>-<hash>.json``; the file also stores the full spec (policy digests
    included), which :func:`load_cached` compares."""
    return Path(out_dir) / "points" / f"{task_id(task)}.json"


def load_cached(path: Path, spec: dict) -> Optional[dict]:
    """The cached result if ``path`` holds one for exactly ``spec`` (else None)."""
    try:
        data = json.loads(Path(path).read_text())
    except (OSError, ValueError):
        return None
    return data if isinstance(data, dict) and data.get("spec") == spec and "result" in data else None


def save_cached(path: Path, spec: dict, result: dict) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps({"spec": spec, "result": result}, indent=None, separators=(",", ":")))
    os.replace(tmp, path)
