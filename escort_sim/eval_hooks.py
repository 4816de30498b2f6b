"""Step hooks for :func:`escort_sim.evaluation.run_episodes` (the experiments' extra needs).

* :class:`TeamSchedule` -- escorts leave and join at fixed steps of every episode (the paper's
  escort loss/gain experiment: 4 -> 3 at step 125 -> 4 at step 250).
* :class:`RewardTrace` -- the team reward of every step of every episode, ``(episodes, T)``.
* :class:`StateTrace` -- any per-env statistic of the state at every step, ``(episodes, T)``.
* :class:`SceneCapture` -- copies of one episode's world at chosen steps (value-function maps).

"Step ``t``" is the env's step counter before a period runs: ``t`` periods have elapsed, so an
event at step 125 happens between period 125 and period 126, and ``RewardTrace.trace[j, t]`` is
the reward of period ``t + 1`` of episode ``j``. Numpy only.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import numpy as np

REMOVE, ADD = "remove", "add"


@dataclass(frozen=True)
class TeamEvent:
    step: int
    """Env step counter at which the event happens (before the next period runs)."""
    action: str
    """``"remove"`` or ``"add"``."""
    slot: int
    """Escort slot that leaves (must be active) or joins (spawned 2.5-3.5 m from the payload)."""

    def __post_init__(self) -> None:
        if self.action not in (REMOVE, ADD):
            raise ValueError(f"TeamEvent action={self.action!r} is invalid: expected 'remove' or 'add'")
        if self.step < 0:
            raise ValueError(f"TeamEvent step={self.step!r} is invalid: expected >= 0")
        if self.slot < 0:
            raise ValueError(f"TeamEvent slot={self.slot!r} is invalid: expected >= 0")


class TeamSchedule:
    """Apply :class:`TeamEvent`s to every running episode when its step counter reaches them.

    ``applied`` counts the events that changed a team (a remove of an inactive slot or an add
    of an active one does nothing and is not counted).
    """

    def __init__(self, events: Sequence[TeamEvent]) -> None:
        self.events = tuple(sorted(events, key=lambda e: e.step))
        self.applied = 0

    def before_step(self, env) -> None:
        steps = env.state.step
        running = ~env.idle
        for ev in self.events:
            if ev.slot >= env.max_escorts:
                raise ValueError(f"TeamEvent slot={ev.slot} is out of range: the env has "
                                 f"escorts.max_count={env.max_escorts} slots")
            for b in np.flatnonzero(running & (steps == ev.step)):
                ok = env.remove_escort(b, ev.slot) if ev.action == REMOVE else env.add_escort(b, ev.slot)
                self.applied += int(ok)

    def after_step(self, env, reward, info) -> None:
        pass


class RewardTrace:
    """``trace (episodes, max_steps)`` float32: the reward of each period, NaN after the end."""

    def __init__(self, episodes: int, max_steps: int) -> None:
        self.trace = np.full((int(episodes), int(max_steps)), np.nan, np.float32)
        self._ids = self._t = self._run = None

    def before_step(self, env) -> None:
        self._ids = env.episode_ids.copy()
        self._t = env.state.step.astype(np.int64)
        self._run = ~env.idle.copy()

    def after_step(self, env, reward, info) -> None:
        run = self._run & (self._ids < self.trace.shape[0]) & (self._t < self.trace.shape[1])
        self.trace[self._ids[run], self._t[run]] = reward[run]


class StateTrace:
    """``trace (episodes, max_steps)`` float32: ``fn(env)`` ((B,) floats) of each running env at
    step counter ``t`` (before period ``t + 1`` runs), NaN where the episode had ended."""

    def __init__(self, episodes: int, max_steps: int, fn) -> None:
        self.trace = np.full((int(episodes), int(max_steps)), np.nan, np.float32)
        self.fn = fn

    def before_step(self, env) -> None:
        ids, t = env.episode_ids, env.state.step.astype(np.int64)
        run = ~env.idle & (ids < self.trace.shape[0]) & (t < self.trace.shape[1])
        if run.any():
            self.trace[ids[run], t[run]] = np.asarray(self.fn(env), np.float32)[run]

    def after_step(self, env, reward, info) -> None:
        pass


SNAPSHOT_FIELDS = ("payload_pos", "payload_dir", "payload_radius", "goal", "escort_pos", "escort_vel",
                   "active", "obstacle_pos", "obstacle_vel", "obstacle_dir", "step")
"""The ``env.state`` fields a :class:`Snapshot` copies (one env's slice of each)."""


@dataclass(frozen=True)
class Snapshot:
    """One env's world at one step (copies; shapes without the batch axis)."""

    episode_id: int
    state: dict
    """``{field: array}`` for :data:`SNAPSHOT_FIELDS`."""
    payload_vel: np.ndarray
    """(2,) the payload's velocity (``env.payload_vel``)."""
    obs: np.ndarray
    """(E, H, C) the escorts' observations at this step."""


class SceneCapture:
    """Snapshots of one episode at every step in ``steps``: of all episodes (or those in
    ``episodes``) that reach the last of them without ending, the one with the lowest id, so the
    choice does not depend on the number of parallel envs. ``snapshots`` lists them in step
    order (empty if no episode got that far)."""

    def __init__(self, steps: Sequence[int], episodes: Sequence[int] | None = None) -> None:
        self.steps = tuple(sorted(set(int(s) for s in steps)))
        if not self.steps or self.steps[0] < 0:
            raise ValueError(f"SceneCapture steps={steps!r} is invalid: expected non-negative step counts")
        self.episodes = None if episodes is None else set(int(e) for e in episodes)
        self._partial: dict[int, list[Snapshot]] = {}

    @property
    def snapshots(self) -> list[Snapshot]:
        done = [j for j, got in self._partial.items() if len(got) == len(self.steps)]
        return list(self._partial[min(done)]) if done else []

    def before_step(self, env) -> None:
        for b in np.flatnonzero(~env.idle):
            j = int(env.episode_ids[b])
            if self.episodes is not None and j not in self.episodes:
                continue
            t = int(env.state.step[b])
            if t in self.steps:
                got = self._partial.setdefault(j, [])
                if len(got) == self.steps.index(t):
                    got.append(Snapshot(j, {f: np.array(getattr(env.state, f)[b]) for f in SNAPSHOT_FIELDS},
                                        np.array(env.payload_vel[b]), np.array(env.obs[b])))

    def after_step(self, env, reward, info) -> None:
        for j in np.asarray(info["episode_ids"])[np.asarray(info["done"])]:
            got = self._partial.get(int(j))
            if got is not None and len(got) < len(self.steps):
                del self._partial[int(j)]  # ended before the last capture step
