"""``EscortParallelEnv``: one world as a PettingZoo ``ParallelEnv``, one agent per escort.

* Agents are named ``escort_0, escort_1, ...`` in the order they join an episode: the team an
  episode starts with gets ``escort_0 .. escort_{n-1}`` (in slot order), and an escort that joins
  later (``escorts.churn_prob``, or :meth:`add_escort`) gets the next unused name. PettingZoo
  never revives an agent, so an escort that leaves is reported ``truncated`` (with
  ``infos[agent]["left"] = True``) and a later arrival is a new agent. ``infos[agent]["slot"]`` is
  the engine's slot, i.e. the escort id of the ROS system (``/escort_<slot>``).
* ``possible_agents`` holds ``escorts.max_count + max_joins`` names: ``max_joins`` arrivals per
  episode after the start (default 64 with ``escorts.churn_prob > 0``, else 0: pass it to use
  :meth:`add_escort`); one more raises ``RuntimeError``.
* Observation ``Box(0, 1, (H, 3 R), float32)`` = (3, 1536) by default, the escort's own three
  scans; action ``Box(-v, v, (2,), float32)`` with ``v = escorts.max_speed`` = 3 m/s (world-frame
  velocity, norm clipped by the engine). A live agent missing from the action dict stands still.
* Reward: the paper's -- every escort gets the team's global reward of the step.
* terminated: goal or collision ends the episode for every agent; truncated: time limit, or
  the escort left. Then ``agents`` is empty until ``reset()``.
* ``reset(seed=s)`` starts episode 0 of seed ``s``; ``reset()`` the next episode: the same
  episodes ``escort-eval --seed s`` runs.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from pettingzoo import ParallelEnv

from escort_sim.config import SimConfig
from escort_rl.spaces import action_space, check_config, episode_info, make_config, observation_space
from escort_rl.world import EpisodeSequence

AGENT_PREFIX = "escort_"
CHURN_MAX_JOINS = 64


class EscortParallelEnv(ParallelEnv):
    metadata = {"name": "escort_v0", "render_modes": [], "is_parallelizable": True}

    def __init__(self, cfg: SimConfig | None = None, seed: int = 0, *, max_joins: int | None = None) -> None:
        self.cfg = check_config(cfg if cfg is not None else make_config())
        if max_joins is None:
            max_joins = CHURN_MAX_JOINS if self.cfg.escorts.churn_prob > 0 else 0
        if isinstance(max_joins, bool) or int(max_joins) < 0:
            raise ValueError(f"max_joins must be an integer >= 0, got {max_joins!r}")
        self.max_escorts = self.cfg.escorts.max_count
        self.possible_agents = [f"{AGENT_PREFIX}{i}" for i in range(self.max_escorts + int(max_joins))]
        self._obs_spaces = {a: observation_space(self.cfg) for a in self.possible_agents}
        self._act_spaces = {a: action_space(self.cfg) for a in self.possible_agents}
        self.render_mode = None
        self.world = EpisodeSequence(self.cfg, seed)
        self.agents: list[str] = []
        self._slot_of: dict[str, int] = {}
        self._agent_of: dict[int, str] = {}
        self._next_name = 0
        self._leaving: dict[str, np.ndarray] = {}  # removed by remove_escort: agent -> last obs

    # ------------------------------------------------------------------ spaces
    def observation_space(self, agent: str):
        return self._obs_spaces[agent]

    def action_space(self, agent: str):
        return self._act_spaces[agent]

    # ------------------------------------------------------------------ PettingZoo API
    def reset(self, seed: int | None = None, options: dict[str, Any] | None = None):
        obs = self.world.reset(seed)
        self._slot_of, self._agent_of, self._next_name, self._leaving = {}, {}, 0, {}
        self.agents = []
        for k in np.flatnonzero(self.world.env.active[0]):
            self._join(int(k))
        return ({a: obs[self._slot_of[a]].copy() for a in self.agents},
                {a: self._info(a) for a in self.agents})

    def step(self, actions: dict[str, Any]):
        if not self.world.running:
            raise RuntimeError("the episode has ended (or never started): call reset() first")
        E = self.max_escorts
        a = np.zeros((E, 2), np.float32)
        for agent, act in actions.items():
            if agent in self._leaving:
                continue  # removed since the last step: its action is moot
            if agent not in self._slot_of:
                raise ValueError(f"action for {agent!r}, which is not a live agent; live agents: {self.agents}")
            v = np.asarray(act, dtype=np.float32)
            if v.shape != (2,):
                raise ValueError(f"action of {agent} must have shape (2,) (vx, vy in m/s), got {v.shape}")
            a[self._slot_of[agent]] = v
        acting = list(self._slot_of)
        obs, reward, terminated, truncated, info = self.world.step(a)
        r, term, trunc, done = float(reward[0]), bool(terminated[0]), bool(truncated[0]), bool(info["done"][0])
        left = info["left"][0]
        out_obs, out_rew, out_term, out_trunc, out_info = {}, {}, {}, {}, {}
        for agent, last in self._leaving.items():  # removed between steps (remove_escort)
            out_obs[agent], out_rew[agent], out_term[agent], out_trunc[agent] = last, 0.0, False, True
            out_info[agent] = {"left": True}
        self._leaving = {}
        for agent in acting:
            k = self._slot_of[agent]
            gone = bool(left[k])
            source = info["final_obs"] if (gone or done) else obs
            out_obs[agent] = source[0, k].copy()
            out_rew[agent] = r
            out_term[agent] = term and not gone
            out_trunc[agent] = trunc or gone
            out_info[agent] = self._info(agent)
            if gone:
                out_info[agent]["left"] = True
                self._drop(agent)
        if done:
            record = episode_info(info["episodes"][0]) if info["episodes"] else None
            for agent in acting:
                if agent in self._slot_of:
                    out_info[agent]["episode"] = record
            self.agents, self._slot_of, self._agent_of = [], {}, {}
        else:
            for k in np.flatnonzero(self.world.env.active[0]):  # joined during the step (churn)
                if int(k) not in self._agent_of:
                    agent = self._join(int(k))  # no action yet: reward 0, not done
                    out_obs[agent], out_rew[agent], out_term[agent], out_trunc[agent] = \
                        obs[0, k].copy(), 0.0, False, False
                    out_info[agent] = self._info(agent)
        return out_obs, out_rew, out_term, out_trunc, out_info

    def render(self) -> None:
        return None

    def close(self) -> None:
        pass

    def state(self) -> np.ndarray:
        """The team's observations (E, H, 3 R) stacked by slot (zeros for empty slots)."""
        return self.world.env.obs[0].copy()

    # ------------------------------------------------------------------ join / leave
    def add_escort(self, slot: int | None = None) -> str | None:
        """An escort joins now (in ``slot``, or the lowest free one), spawned by the engine
        2.5-3.5 m from the payload; it is a live agent from now on (its first observation:
        :meth:`observe`). Returns its name, or None when the slot (or every slot) is taken."""
        if not self.world.running:
            raise RuntimeError("no episode is running: call reset() first")
        self._check_name_left()
        active = self.world.env.active[0]
        if slot is None:
            free = np.flatnonzero(~active)
            if free.size == 0:
                return None
            slot = int(free[0])
        if not self.world.env.add_escort(0, int(slot)):
            return None
        return self._join(int(slot))

    def remove_escort(self, agent: str) -> None:
        """``agent`` leaves now; the next ``step`` reports it truncated with ``left = True``."""
        if agent not in self._slot_of:
            raise ValueError(f"{agent!r} is not a live agent; live agents: {self.agents}")
        k = self._slot_of[agent]
        self._leaving[agent] = self.world.env.obs[0, k].copy()
        self.world.env.remove_escort(0, k)
        self._drop(agent)

    def observe(self, agent: str) -> np.ndarray:
        """The current observation (H, 3 R) of a live agent."""
        if agent not in self._slot_of:
            raise ValueError(f"{agent!r} is not a live agent; live agents: {self.agents}")
        return self.world.env.obs[0, self._slot_of[agent]].copy()

    # ------------------------------------------------------------------ helpers
    def _check_name_left(self) -> None:
        if self._next_name >= len(self.possible_agents):
            raise RuntimeError(f"all {len(self.possible_agents)} agent names of this episode are used "
                               f"(escorts.max_count + max_joins): raise max_joins (possible_agents is fixed per env)")

    def _join(self, k: int) -> str:
        self._check_name_left()
        agent = self.possible_agents[self._next_name]
        self._next_name += 1
        self._slot_of[agent], self._agent_of[k] = k, agent
        self.agents.append(agent)
        return agent

    def _drop(self, agent: str) -> None:
        k = self._slot_of.pop(agent)
        del self._agent_of[k]
        self.agents.remove(agent)

    def _info(self, agent: str) -> dict[str, Any]:
        return {"slot": self._slot_of[agent], "episode_id": self.world.episode_id}
