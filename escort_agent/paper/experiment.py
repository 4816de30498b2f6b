"""What an experiment is: its tasks (cached points), the analysis of their results into claim
rows and figure series, and its figures. Concrete experiments live in ``exp_*.py``; the
ordered registry is :data:`escort_agent.paper.registry.EXPERIMENTS`."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Optional, Protocol

from .models import ModelSet
from .points import task_id

PUBLISHED_SEED = 2
"""Base seed of every published number: training uses seed 1000 (train.seed) and the
in-training evaluations seed 1 (train.eval_seed), so seed 2 episodes were never trained on or
used to pick a checkpoint."""
RESERVED_SEEDS = (0, 1, 1000)
"""Seeds escort-paper refuses: 1000 trains, 1 selects checkpoints, 0 is escort-eval's default."""

FULL_DENSITIES = (0, 10, 20, 30, 40, 50, 60, 70, 80, 90)
QUICK_DENSITIES = (30, 50, 90)


@dataclass(frozen=True)
class Settings:
    quick: bool = False
    episodes: int = 100
    """Episodes per point (the paper: 100 iterations)."""
    seed: int = PUBLISHED_SEED

    @property
    def densities(self) -> tuple[int, ...]:
        return QUICK_DENSITIES if self.quick else FULL_DENSITIES

    @property
    def long_episodes(self) -> int:
        """Episodes per point of the loss/gain experiment (the paper: 1,000 = 10 x 100)."""
        return 10 * self.episodes


class Task(Protocol):
    label: str

    @property
    def cost(self) -> int: ...

    def needs(self) -> tuple[str, ...]:
        """Policies (model names) it cannot run without."""

    def spec(self, models: ModelSet) -> dict: ...

    def local_spec(self) -> dict: ...

    def run(self, models: ModelSet, on_episodes=None) -> dict: ...


class Context:
    """Results of the tasks of one run: ``result(task)`` is None when a policy was missing."""

    def __init__(self, models: ModelSet, results: dict[str, Optional[dict]], missing: dict[str, str]) -> None:
        self.models = models
        self._results = results
        self._missing = missing

    def result(self, task: Task) -> Optional[dict]:
        return self._results.get(task_id(task))

    def missing(self, task: Task) -> str:
        return self._missing.get(task_id(task), "")


class Experiment:
    name: str = ""
    title: str = ""
    paper: str = ""
    """What the paper reports (one paragraph, quoted or paraphrased with its figure)."""
    method: str = ""
    """How we measure it (one paragraph for docs/results.md)."""

    def tasks(self, s: Settings) -> list:
        raise NotImplementedError

    def analyse(self, s: Settings, ctx: Context) -> dict:
        """``{"rows": [...], "series": {...}, "notes": [...], "missing": [...]}``."""
        raise NotImplementedError

    def plot(self, entry: dict, out_dir: Path) -> list[Path]:
        return []
