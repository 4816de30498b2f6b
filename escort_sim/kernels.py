"""The batched kernels of the Payload Protection Task over B environments (numba).

State lives in named arrays owned by the caller (:class:`escort_sim.state.EnvState`, held by
``escort_sim.env.EscortEnv``); every kernel reads and writes them explicitly and keeps no
state of its own. Work is parallel over environments only (``prange``), and each environment
consumes its own RNG stream in a fixed order, so results do not depend on the batch size or
on the number of threads. The ``prange`` loops only call serial per-env helpers (a write
through a NamedTuple attribute directly in a ``prange`` body is dropped by numba 0.68.1), and
no parameter of a ``prange`` function may be called ``sched``: numba's parallel lowering names
its own scheduling argument so and the two collide (a confusing typing error).

Per control period (:func:`step_one`), for each running env:
  1. physics (:func:`escort_sim.physics.physics_period`): actions, sub-steps, collisions;
  2. goal / time-limit checks, the team reward, cordon breach accounting (with
     ``payload.control = "policy"``: the goal is reached within ``payload.goal_tolerance`` and
     the reward is the payload agent's progress term, docs/model.md);
  3. LiDAR scans and observation history of active escorts (:mod:`escort_sim.sensing`),
     then optional team churn (training);
  4. with auto-reset, a finished env records its episode and starts its next one in place
     (:mod:`escort_sim.spawn`).
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numba as nb

from .config import SimConfig
from .force_grid import grid_dims
from .metrics import Outcome
from .physics import cordon_penalty, goal_distance_now, new_physics_scratch, physics_period
from .rng import uniform
from .sensing import sense_env, sense_one
from .spawn import clear_slot, reset_one, spawn_escort

__all__ = ["KernelParams", "clear_slot", "params_from_config", "reset_kernel", "sense_one", "spawn_escort",
           "step_kernel", "step_kernel_serial", "step_one"]


class KernelParams(NamedTuple):
    """Scalars of the config in the form the kernels take (built by :func:`params_from_config`)."""

    world: float
    dt: float
    substeps: int
    payload_radius: float
    payload_speed: float
    goal_distance: float
    steps_to_goal: int
    payload_force: bool
    transform: bool
    transform_freq: float
    transform_max_radius: float
    obstacle_radius: float
    obstacle_max_speed: float
    v0_mean: float
    v0_std: float
    tau: float
    V0: float
    sigma: float
    dt_e: float
    cutoff: float
    cos_phi: float
    out_weight: float
    fluct_std: float
    spawn_min_payload: float
    escort_radius: float
    escort_max_speed: float
    spawn_min: float
    spawn_max: float
    team_count: int
    team_min: int
    churn_prob: float
    n_beams: int
    max_range: float
    r_step: float
    r_goal: float
    r_collision: float
    cordon_coef: float
    cordon_radius: float
    max_steps: int
    n_cells: int
    payload_policy: bool
    goal_tolerance: float
    beacon_radius: float
    r_progress: float


def params_from_config(cfg: SimConfig) -> KernelParams:
    w, p, o, e, l, r = cfg.world, cfg.payload, cfg.obstacles, cfg.escorts, cfg.lidar, cfg.reward
    return KernelParams(
        world=float(w.size), dt=float(w.dt), substeps=int(w.substeps),
        payload_radius=float(p.radius), payload_speed=float(p.speed), goal_distance=float(p.goal_distance),
        steps_to_goal=int(cfg.steps_to_goal), payload_force=bool(p.social_force), transform=bool(p.transform),
        transform_freq=float(p.transform_freq), transform_max_radius=float(p.transform_max_radius),
        obstacle_radius=float(o.radius), obstacle_max_speed=float(o.max_speed), v0_mean=float(o.desired_speed),
        v0_std=float(o.desired_speed_std), tau=float(o.relaxation_time), V0=float(o.potential_strength),
        sigma=float(o.potential_range), dt_e=float(o.ellipse_step_time), cutoff=float(o.cutoff),
        cos_phi=math.cos(math.radians(o.vision_angle_deg / 2.0)), out_weight=float(o.out_of_view_weight),
        fluct_std=float(o.fluctuation_std), spawn_min_payload=float(o.spawn_min_payload_distance),
        escort_radius=float(e.radius), escort_max_speed=float(e.max_speed),
        spawn_min=float(e.spawn_min_distance), spawn_max=float(e.spawn_max_distance),
        team_count=int(e.count), team_min=int(e.count_min), churn_prob=float(e.churn_prob),
        n_beams=int(l.n_beams), max_range=float(l.max_range),
        r_step=float(r.step), r_goal=float(r.goal), r_collision=float(r.collision),
        cordon_coef=float(r.cordon_coef), cordon_radius=float(r.cordon_radius),
        max_steps=int(cfg.episode.max_steps), n_cells=int(grid_dims(float(w.size), float(o.cutoff))),
        payload_policy=p.control == "policy", goal_tolerance=float(p.goal_tolerance),
        beacon_radius=float(p.beacon_radius), r_progress=float(r.progress),
    )


# --------------------------------------------------------------------------- team churn

@nb.njit(cache=True)
def _churn(b, S, P, out):
    """Training-time team change after sensing: with probability churn_prob one escort leaves
    (its last observation goes to ``out.final_obs`` for bootstrapping) or one joins (it is
    sensed now; the others see it from the next step)."""
    active, rng = S.active, S.rng
    E = active.shape[1]
    if P.churn_prob <= 0.0 or P.team_min <= 0 or uniform(rng, b) >= P.churn_prob:
        return
    n = 0
    for k in range(E):
        if active[b, k]:
            n += 1
    cap = min(P.team_count, E)
    leave = n >= cap or (n > P.team_min and uniform(rng, b) < 0.5)
    if leave and n > P.team_min and n > 0:
        pick = int(uniform(rng, b) * n)
        for k in range(E):
            if active[b, k]:
                if pick == 0:
                    out.left[b, k] = True
                    out.final_obs[b, k] = S.obs[b, k]
                    clear_slot(b, k, S)
                    break
                pick -= 1
    elif n < cap:
        for k in range(E):
            if not active[b, k] and not out.left[b, k]:
                spawn_escort(b, k, S, P)
                S.fresh[b, k] = True
                sense_one(b, k, S, P)
                break


# --------------------------------------------------------------------------- drivers

@nb.njit(cache=True)
def step_one(b, actions, S, P, run, out, scratch):
    """One control period of env b (serial): physics, reward, sensing, churn, episode end and
    auto-reset; writes every ``out`` field of env b. scratch: a :class:`PhysicsScratch` of
    this thread (:func:`new_physics_scratch`; overwritten, so one serves envs in turn)."""
    E = actions.shape[1]
    out.reward[b] = 0.0
    out.terminated[b] = False
    out.truncated[b] = False
    out.done[b] = False
    for k in range(E):
        out.left[b, k] = False
    if run.idle[b]:
        return
    d_before = goal_distance_now(b, S, P) if P.payload_policy else 0.0
    code = physics_period(b, actions, S, P, scratch)
    S.step[b] += 1
    pen, inside = cordon_penalty(b, S, P)
    if inside:
        S.breach_steps[b] += 1
    if P.payload_policy:  # the payload agent: progress toward the goal, no step or cordon term
        d_after = goal_distance_now(b, S, P)
        r = P.r_progress * (d_before - d_after) / P.goal_distance
        reached = d_after < P.goal_tolerance
    else:
        r = P.r_step - P.cordon_coef * pen
        reached = S.step[b] >= P.steps_to_goal
    if code != Outcome.RUNNING:
        r += P.r_collision
        out.terminated[b] = True
    elif reached:
        code = Outcome.GOAL
        r += P.r_goal
        out.terminated[b] = True
    elif S.step[b] >= P.max_steps:
        code = Outcome.TIMEOUT
        out.truncated[b] = True
    S.outcome[b] = code
    S.episode_return[b] += r
    out.reward[b] = r
    sense_env(b, S, P)
    if code == Outcome.RUNNING:
        _churn(b, S, P, out)
        return
    # episode finished
    out.done[b] = True
    n_active = 0
    for k in range(E):
        out.final_active[b, k] = S.active[b, k]
        if S.active[b, k]:
            n_active += 1
    out.final_obs[b] = S.obs[b]
    if P.payload_policy:
        out.final_payload_obs[b] = S.payload_obs[b]
    out.ep_outcome[b] = code
    out.ep_length[b] = S.step[b]
    out.ep_breach[b] = S.breach_steps[b]  # steps with a breach; the shell turns it into a percentage
    out.ep_return[b] = S.episode_return[b]
    out.ep_escorts[b] = n_active
    if run.auto_reset:
        nxt = run.episode_ids[b] + run.episode_stride
        if run.num_episodes >= 0 and nxt >= run.num_episodes:
            run.idle[b] = True
            return
        run.episode_ids[b] = nxt
        # respawn_team: the slots active at the end come back (ROS sim / manual teams)
        reset_one(b, out.final_active if run.respawn_team else run.team, run.seed, nxt, S, P)
        sense_env(b, S, P)


ENVS_PER_SCRATCH = 4
"""Envs that :func:`step_kernel` steps in turn with one :class:`PhysicsScratch` (one allocation
of its 16 arrays per chunk instead of per env; a chunk is the unit the threads share)."""


@nb.njit(cache=True, parallel=True)
def step_kernel(actions, S, P, run, out):
    """One control period for every env that is not ``run.idle``; see :func:`step_one`.

    actions (B, E, 2) float32 (already finite); S an :class:`EnvState`, P :class:`KernelParams`,
    run a :class:`Schedule`, out the :class:`StepOutputs` (written for every env).
    """
    B = actions.shape[0]
    for c in nb.prange((B + ENVS_PER_SCRATCH - 1) // ENVS_PER_SCRATCH):
        scratch = new_physics_scratch(actions.shape[1], S.obstacle_pos.shape[1], P)  # one per chunk of envs
        for b in range(c * ENVS_PER_SCRATCH, min(B, (c + 1) * ENVS_PER_SCRATCH)):
            step_one(b, actions, S, P, run, out, scratch)


@nb.njit(cache=True, error_model="numpy")
def step_kernel_serial(actions, S, P, run, out):
    """:func:`step_kernel` in one thread without the parallel launch (~10 us a call, which is
    most of a B = 1 step); the same results to the bit.

    ``error_model="numpy"`` is what numba compiles a ``prange`` body (and every function it
    calls) with; the callees inherit it from here too. With numba's default ("python") every
    division carries a zero check that can raise, which made this twin slower than the parallel
    kernel on one thread. Every run where the old twin did not raise gives the same bits
    (``bench/trajectory_check.py``); the parallel kernel always ran this way."""
    scratch = new_physics_scratch(actions.shape[1], S.obstacle_pos.shape[1], P)
    for b in range(actions.shape[0]):
        step_one(b, actions, S, P, run, out, scratch)


@nb.njit(cache=True)
def reset_env(b, S, P, run):
    """Start episode ``run.episode_ids[b]`` in env b with team ``run.team`` and sense it."""
    reset_one(b, run.team, run.seed, run.episode_ids[b], S, P)
    sense_env(b, S, P)


@nb.njit(cache=True, parallel=True)
def reset_kernel(mask, S, P, run):
    """Reset every env with ``mask[b]`` to the start of episode ``run.episode_ids[b]``."""
    for b in nb.prange(mask.shape[0]):
        if mask[b]:
            reset_env(b, S, P, run)
