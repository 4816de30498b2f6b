"""The policies the paper's experiments run, where they live, and how they are checked.

Each :class:`ModelSpec` names a file in ``models/`` (or an override ``--policy NAME=PATH``),
the team sizes the experiments run it at, and the escort-train command that makes it
(``escort-paper --train``). A policy that is missing is reported and its points are skipped;
a policy that is present but unusable -- unreadable, another observation contract, trained
for another team size, or an escort policy where a payload policy is expected -- is bad input
(:class:`PaperInputError`, exit code 2) found before any work starts.
"""

from __future__ import annotations

import hashlib
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

from escort_sim.config import SimConfig

REPO = Path(__file__).resolve().parents[2]
MODELS_DIR = REPO / "models"


class PaperInputError(ValueError):
    """Bad input to escort-paper (exit code 2); the message is one line that says why."""


@dataclass(frozen=True)
class ModelSpec:
    name: str
    """Short name used by experiments and ``--policy NAME=PATH``."""
    file: str
    """File name in the models directory."""
    what: str
    teams: tuple[int, ...]
    """Team sizes the experiments run it at (checked against its training config)."""
    agent: str = "escort"
    """``"escort"`` (one shared policy per escort) or ``"payload"`` (the payload drives itself)."""
    train_stages: tuple[tuple[str, ...], ...] = ()
    """escort-train arguments of each training stage (``escort-paper --train``), without
    ``--out``; a later stage starts from the previous one (``--init``, escort_agent/paper/training.py)."""
    keep: Literal["best", "end"] = "best"
    """Which export of the last stage ``escort-paper --train`` ships: ``"best"`` (``policy_best.pt``,
    the seed-1 rule) or ``"end"`` (``policy.pt``: the no-cordon pair is compared at equal samples)."""
    start: str = ""
    """A checkpoint (path relative to the repository) that stands for the output of stages
    0 .. :attr:`start_stage`: when the file exists, those stages are not run and the next one
    starts from it (``--init``)."""
    start_stage: int = 0
    """The last stage that :attr:`start` stands for (0: the distilled start; 1: drl3's two stages)."""

    def start_path(self) -> Path | None:
        """:attr:`start` when it names an existing file, else None (stage 0 runs)."""
        path = REPO / self.start if self.start else None
        return path if path is not None and path.is_file() else None

    def train_text(self, out: str = "DIR/train") -> str:
        """The stages as shell commands (the documented record)."""
        runs = [f"{out}/{self.name}/s{i}" for i in range(len(self.train_stages))]
        text = " && ".join(
            "escort-train " + " ".join(args) + (f" --init {runs[i - 1]}/checkpoint.pt" if i else "") + f" --out {runs[i]}"
            for i, args in enumerate(self.train_stages))
        if self.start:
            skipped = "stage 0 is" if self.start_stage == 0 else f"stages 0-{self.start_stage} are"
            text += f" ({skipped} skipped when {self.start} exists: stage {self.start_stage + 1} then starts from it)"
        return text


_DISTILL = ("--set", "train.distill_steps=3000000", "--set", "train.distill_beta_frac=0.8",
            "--set", "train.eval_every=1000000", "--set", "train.threads=1")
"""The distilled start: DAgger imitation of the interceptor (escort-train's default teacher), whose
critic learns the teacher's returns under the standard reward (cordon term on). The run that made
models/escorts3_obs50_distilled.pt (its export), the start of every 3-escort fine-tune."""
_DISTILLED_START = "models/escorts3_obs50_distilled.pt"
_FINETUNE = ("--set", "train.teacher=", "--set", "train.distill_steps=0", "--set", "train.separate_critic=true",
             "--set", "train.critic_warmup_steps=300000", "--set", "train.actor_lr_warmup_steps=300000",
             "--set", "train.lr=1e-4", "--set", "train.norm_value=true", "--set", "train.ref_kl_coef=0.3",
             "--set", "train.ref_kl_anneal_steps=1500000", "--set", "train.num_envs=128",
             "--set", "train.minibatch_size=4096", "--set", "train.target_kl=0.02",
             "--set", "train.lr_anneal_steps=12000000", "--set", "train.eval_every=1000000",
             "--set", "train.bf16=false", "--set", "train.threads=1", "--set", "train.max_wall_s=14400")
"""The standard PPO fine-tune from the distilled start (docs/training.md): the learning rate anneals over
12 M samples and the run stops at its stage's --total-steps (5-6 M), so it stays at 50-100% of 1e-4;
fp32 (as the shipped runs)."""
_FT_3 = ("--escorts", "3", "--obstacles", "50", "--total-steps", "6000000")
"""The standard policy's fine-tune: the schedule above run to 6 M samples (the shipped run, training
seed 1001, was stopped by its wall limit at 2.90 M and resumed to 5.95 M; the seed-1 rule kept its
5.01 M export)."""
_FT_3_TWIN = ("--escorts", "3", "--obstacles", "50", "--total-steps", "5000000")
"""The no-cordon experiment's pair (training seed 1000): the same schedule to 5 M samples, for the
standard reward and for ``reward.cordon_coef=0`` alike (3.0-3.07 M, then resumed to 5 M)."""
_DISTILL_3 = ("--escorts", "3", "--obstacles", "50", "--total-steps", "3000000") + _DISTILL

_DRL3_STAGES = (_DISTILL_3, _FT_3 + _FINETUNE + ("--seed", "1001"))
"""drl3's two stages (the distilled start, then the standard fine-tune)."""
_CANONICAL = ("--set", "train.canonical=true")
_VARIABLE_DAGGER = ("--escorts", "1-6", "--obstacles", "50", "--total-steps", "3000000",
                    "--set", "train.distill_steps=3000000", "--set", "train.distill_beta_frac=0.8",
                    "--set", "train.eval_every=500000", "--set", "train.threads=1", "--set", "train.canonical=true")
"""The variable team's first DAgger (3 M samples, the teacher's share decaying over 80 %)."""
"""The scans read in the payload's frame (docs/training.md, "The payload's frame")."""
_CDISTILL = ("--total-steps", "2000000", "--set", "train.eval_every=500000", "--set", "train.distill_steps=2000000",
             "--set", "train.distill_beta_frac=0.8", "--set", "train.threads=1") + _CANONICAL
"""The 2-escort and 1-escort distilled starts: 2 M samples of DAgger of the interceptor in the payload's frame
(runs/cdist_e2 and runs/cdist_e1, models/README.md)."""
_CDISTILL_2 = ("--escorts", "2", "--obstacles", "50") + _CDISTILL
_CDISTILL_1 = ("--escorts", "1", "--obstacles", "30") + _CDISTILL
_DISTILLED_START_2 = "models/escorts2_obs50_distilled.pt"
_DISTILLED_START_1 = "models/escorts1_obs30_distilled.pt"
_FT_2 = ("--escorts", "2", "--obstacles", "50", "--total-steps", "4194304")
_FT_1 = ("--escorts", "1", "--obstacles", "30", "--total-steps", "3629056")
"""drl2's and drl1's fine-tunes: the standard schedule, training seed 1000, to the samples the shipped runs
reached when their 6,600 s wall limit stopped them (runs/cft_e2_s1000, runs/cft_e1_s1000; their ends)."""
_DAGGER_UNDER = ("--escorts", "3", "--obstacles", "50", "--set", "train.distill_beta_frac=0.8",
                 "--set", "train.eval_every=400000", "--set", "train.threads=1", "--set", "train.keep_exports=true",
                 "--set", "train.bf16=false")
"""A DAgger of the interceptor from drl3 under a perturbation (the robust and transformed files;
models/README.md): the perturbation, samples and seed are added per spec."""

TWIN, NO_CORDON = "twin", "nocordon"
"""The no-cordon experiment's pair (and the value maps'): the standard-reward twin and the policy trained
without the cordon term."""
ROBUST = "robust"
"""The policy trained under fluctuation (the fluctuation experiment's diagnostic; models/README.md)."""
TRANSFORMED = "transformed"
"""The policy trained under the 1 Hz payload transform (the transform experiment's diagnostic; models/README.md)."""
TRANSFORM_1HZ = {"payload.transform": True, "payload.transform_freq": 1.0}
"""The payload transform at 1 Hz: the transform experiment's claim point, where its diagnostics run and
the transformed policy was trained."""


FLUCT_KEY = "obstacles.fluctuation_std"


def paper_to_ours(std_paper: float, dt: float = SimConfig().world.dt) -> float:
    """The paper's fluctuation std (an acceleration drawn once per 0.2 s control step, m/s^2)
    in our unit (white noise in dw/dt, m/s^2 per sqrt(s)): equal velocity-kick variance per step,
    ``(std_paper * dt)^2 = std_ours^2 * dt`` (docs/model.md, "Fluctuation unit")."""
    return round(std_paper * math.sqrt(dt), 6)


FLUCT_2 = {FLUCT_KEY: paper_to_ours(2.0)}
"""The paper's fluctuation std 2.0 in our unit: the fluctuation experiment's claim point, where its
diagnostics run and the robust policy was trained."""


def set_args(overrides: dict) -> tuple[str, ...]:
    """``{"a.b": True, "c.d": 1.0}`` -> ``("--set", "a.b=true", "--set", "c.d=1.0")`` (escort-train / escort-eval)."""
    return tuple(x for k, v in overrides.items()
                 for x in ("--set", f"{k}={str(v).lower() if isinstance(v, bool) else v}"))


MODELS: dict[str, ModelSpec] = {m.name: m for m in (
    ModelSpec("drl1", "escorts1_obs30.pt",
              "1 escort, trained at 30 obstacles: DAgger of the interceptor, then the standard PPO fine-tune, both "
              "with the scans read in the payload's frame (train.canonical)", (1,), start=_DISTILLED_START_1, keep="end",
              train_stages=(_CDISTILL_1, _FT_1 + _FINETUNE + _CANONICAL + ("--seed", "1000"))),
    ModelSpec("drl2", "escorts2_obs50.pt",
              "2 escorts, trained at 50 obstacles: DAgger of the interceptor, then the standard PPO fine-tune, both "
              "with the scans read in the payload's frame (train.canonical)", (2,), start=_DISTILLED_START_2, keep="end",
              train_stages=(_CDISTILL_2, _FT_2 + _FINETUNE + _CANONICAL + ("--seed", "1000"))),
    ModelSpec("drl3", "escorts3_obs50.pt",
              "3 escorts at 50 obstacles (the standard policy): the distilled start (DAgger of the interceptor), "
              "then the standard PPO fine-tune to 6 M samples", (3,), start=_DISTILLED_START,
              train_stages=_DRL3_STAGES),
    ModelSpec(TWIN, "escorts3_obs50_twin.pt",
              "3 escorts at 50 obstacles, the standard reward's twin of nocordon: the same distilled start, "
              "training seed 1000, recipe and samples (5 M), only the reward differs; the no-cordon and "
              "value-map experiments compare the two at their ends", (3,), start=_DISTILLED_START, keep="end",
              train_stages=(_DISTILL_3, _FT_3_TWIN + _FINETUNE + ("--seed", "1000"))),
    ModelSpec("variable", "escorts1-6_obs50.pt",
              "1-6 escorts, random team per episode, churn: DAgger of the interceptor (the distilled start's recipe), "
              "the scans read in the payload's frame (train.canonical), then 3 M more samples of DAgger with the "
              "teacher's share decaying over the first 20 % (training seed 1001)",
              (3, 4), train_stages=(_VARIABLE_DAGGER, _VARIABLE_DAGGER[:6] + (
                  "--seed", "1001", "--set", "train.distill_steps=3000000", "--set", "train.distill_beta_frac=0.2",
                  "--set", "train.eval_every=500000", "--set", "train.threads=1", "--set", "train.canonical=true")),
              keep="end"),
    ModelSpec(NO_CORDON, "escorts3_obs50_nocordon.pt",
              "3 escorts at 50 obstacles: the same distilled start as drl3 and twin (DAgger of the interceptor), then the "
              "standard PPO fine-tune with reward.cordon_coef=0 (no cordon term); seed, recipe, samples and start "
              "as twin", (3,), start=_DISTILLED_START, keep="end",
              train_stages=(_DISTILL_3, _FT_3_TWIN + _FINETUNE + ("--seed", "1000", "--set", "reward.cordon_coef=0"))),
    ModelSpec(ROBUST, "escorts3_obs50_robust.pt",
              "3 escorts at 50 obstacles trained under the paper's std-2.0 social-force fluctuation: the standard "
              f"policy, then a DAgger of the interceptor with {FLUCT_KEY}={FLUCT_2[FLUCT_KEY]} (a diagnostic of "
              "the fluctuation experiment; the paper's policy, drl3, was trained without)", (3,),
              start="models/escorts3_obs50.pt", start_stage=1, train_stages=_DRL3_STAGES + (
                  ("--total-steps", "1200000", "--seed", "1009", "--set", "train.distill_steps=1200000")
                  + set_args(FLUCT_2) + _DAGGER_UNDER,)),
    ModelSpec(TRANSFORMED, "escorts3_obs50_transformed.pt",
              "3 escorts at 50 obstacles trained under the 1 Hz payload transform: the standard policy, then a "
              "DAgger of the interceptor with payload.transform=true, payload.transform_freq=1.0 (a diagnostic of "
              "the transform experiment; the paper's policy, drl3, was trained with a constant payload)", (3,),
              start="models/escorts3_obs50.pt", start_stage=1, keep="end", train_stages=_DRL3_STAGES + (
                  ("--total-steps", "800000", "--seed", "1014", "--set", "train.distill_steps=800000")
                  + set_args(TRANSFORM_1HZ) + _DAGGER_UNDER,)),
    ModelSpec("payload", "payload_drl.pt",
              "the payload alone, driving itself from its own LiDAR (payload.control=policy)", (0,),
              agent="payload",
              train_stages=(
                  # 1: DAgger of driving straight at the goal (train.teacher=goal) among 20 obstacles;
                  # the policy starts as the straight-line payload
                  ("--escorts", "0", "--obstacles", "20", "--total-steps", "400000", "--seed", "11",
                   "--set", "payload.control=policy", "--set", "train.teacher=goal",
                   "--set", "train.distill_steps=400000", "--set", "train.lr=1e-3", "--set", "train.bf16=false",
                   "--set", "train.num_envs=128", "--set", "train.minibatch_size=4096",
                   "--set", "train.eval_every=200000", "--set", "train.threads=1"),
                  # 2: the standard PPO fine-tune (critic warm-up, KL toward the clone) from the team-less reward
                  ("--escorts", "0", "--obstacles", "20", "--total-steps", "6000000", "--seed", "12",
                   "--set", "payload.control=policy", "--set", "train.teacher=", "--set", "train.distill_steps=0",
                   "--set", "train.separate_critic=true", "--set", "train.critic_warmup_steps=300000",
                   "--set", "train.actor_lr_warmup_steps=300000", "--set", "train.lr=2e-4",
                   "--set", "train.norm_value=true", "--set", "train.ref_kl_coef=0.3",
                   "--set", "train.ref_kl_anneal_steps=1500000", "--set", "train.num_envs=128",
                   "--set", "train.minibatch_size=4096", "--set", "train.target_kl=0.02",
                   "--set", "train.finetune_log_std=-2.5", "--set", "train.eval_every=300000",
                   "--set", "train.threads=1", "--set", "train.max_wall_s=3000"))),
)}


def critic_file(path: Path) -> Path:
    from escort_agent.critic import critic_path

    return Path(critic_path(path))


def file_digest(path: Path) -> str:
    """First 16 hex digits of the file's SHA-256 (part of every cached point's identity, so a
    newly shipped policy invalidates exactly the points that ran the old one)."""
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for chunk in iter(lambda: fh.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()[:16]


class ModelSet:
    """Resolved model paths (``models_dir`` plus overrides) and lazily loaded policies."""

    def __init__(self, models_dir: Path = MODELS_DIR, overrides: dict[str, str] | None = None) -> None:
        self.models_dir = Path(models_dir)
        self.overrides = dict(overrides or {})
        for name in self.overrides:
            if name not in MODELS:
                raise PaperInputError(f"--policy {name}=...: unknown policy name {name!r}; "
                                      f"expected one of {', '.join(MODELS)}")
        self._loaded: dict[str, Any] = {}
        self._digests: dict[str, str] = {}

    def path(self, name: str) -> Path:
        if name in self.overrides:
            return Path(self.overrides[name])
        return self.models_dir / MODELS[name].file

    def present(self, name: str) -> bool:
        return self.path(name).is_file()

    def critic_path(self, name: str) -> Path:
        return critic_file(self.path(name))

    def digest(self, name: str, critic: bool = False) -> str:
        key = name + (".critic" if critic else "")
        if key not in self._digests:
            self._digests[key] = file_digest(self.critic_path(name) if critic else self.path(name))
        return self._digests[key]

    def missing_message(self, name: str) -> str:
        m = MODELS[name]
        how = (f"`escort-paper --train` makes it ({m.train_text()})" if m.train_stages
               else "it is shipped in models/ by the training work")
        return f"policy {name!r} ({m.what}) is missing: no file {self.path(name)}; {how}"

    def check(self, name: str, teams: tuple[int, ...] | None = None) -> None:
        """Load and validate a present policy for ``teams`` (default: the spec's); raises
        :class:`PaperInputError` with one line if it cannot serve them."""
        self.load(name)
        meta_cfg = self._loaded[name].meta.get("config", {}) or {}
        esc = meta_cfg.get("escorts", {}) or {}
        control = (meta_cfg.get("payload", {}) or {}).get("control", "line")
        spec = MODELS[name]
        path = self.path(name)
        if spec.agent == "payload":
            if control != "policy":
                raise PaperInputError(f"policy {path} ({name!r}) is an escort policy, but {name!r} must be a "
                                      f"payload policy (trained with payload.control=policy)")
            return
        if control == "policy":
            raise PaperInputError(f"policy {path} ({name!r}) is a payload policy (payload.control=policy), "
                                  f"expected an escort policy")
        lo, hi = int(esc.get("count_min", 0) or 0), int(esc.get("count", 0) or 0)
        if lo == 0:
            lo = hi
        for k in teams or spec.teams:
            if not lo <= k <= hi:
                trained = f"{hi} escorts" if lo == hi else f"{lo}-{hi} escorts"
                raise PaperInputError(f"policy {path} ({name!r}) was trained for {trained}, but the "
                                      f"experiments run it with {k}")

    def load(self, name: str):
        """The :class:`~escort_agent.policy.LoadedPolicy` (validated against the default config)."""
        if name not in self._loaded:
            from escort_agent.policy import PolicyError, load_policy

            path = self.path(name)
            if not path.is_file():
                raise PaperInputError(self.missing_message(name))
            try:
                self._loaded[name] = load_policy(path, policy_config(MODELS[name]))
            except PolicyError as exc:
                raise PaperInputError(str(exc)) from None
        return self._loaded[name]

    def load_critic(self, name: str):
        from escort_agent.critic import load_critic

        path = self.critic_path(name)
        try:
            return load_critic(path)
        except (ValueError, OSError) as exc:
            raise PaperInputError(str(exc)) from None


def policy_config(spec: ModelSpec) -> SimConfig:
    """The config a policy is validated against at load (observation contract, max speed)."""
    if spec.agent == "payload":
        return SimConfig().replace(**{"escorts.count": 0, "payload.control": "policy"})
    return SimConfig()
