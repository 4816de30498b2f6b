"""The closest VMAS 1.5.2 equivalent of one Payload Protection Task env (benchmark only).

Imported only by ``bench/_peer_worker.py`` inside the benchmark venv (.venv-bench); the project
never imports VMAS or torch from ``escort_sim``.

Scene (per env, batched over ``num_envs`` by VMAS):
  * 3 escort agents, Sphere r = 0.5, holonomic (VMAS default dynamics), collidable; each carries
    three Lidar sensors of 512 rays over 360 deg, max range 8 m, filtered by entity type:
    escorts (VMAS skips the casting agent itself), payload, obstacles;
  * a payload disc r = 1.5 and ``n_obstacles`` obstacle discs r = 0.5, all collidable movable
    Landmarks moving at a scripted constant velocity (payload 0.25 m/s, obstacles 0.77 m/s,
    random headings): the velocity is re-imposed in ``pre_step`` before every VMAS step, so the
    VMAS physics (collision forces, drag) only acts within one step. VMAS has no crowd model.
  * world 50 m x 50 m centred at 0. VMAS has no torus (``x_semidim`` only clamps), so positions
    are wrapped with a modulo in ``post_step`` (cheap); LiDAR and collisions do not see across
    the seam as ours do.
  * dt = 0.2 s, ``substeps`` physics sub-steps (default 1, VMAS's default; ours uses 4),
  * observation = the three LiDAR scans concatenated (3 x 512 per agent); this is what makes
    VMAS cast the rays each step. Reward 0, never done (VMAS envs do not auto-reset).
"""

from __future__ import annotations

import math

import torch

from vmas.simulator.core import Agent, Landmark, Sphere, World
from vmas.simulator.scenario import BaseScenario
from vmas.simulator.sensors import Lidar

WORLD = 50.0
N_BEAMS = 512
MAX_RANGE = 8.0


class EscortScenario(BaseScenario):
    def make_world(self, batch_dim: int, device: torch.device, **kwargs):
        self.n_escorts = int(kwargs.pop("n_escorts", 3))
        self.n_obstacles = int(kwargs.pop("n_obstacles", 50))
        self.n_beams = int(kwargs.pop("n_beams", N_BEAMS))
        substeps = int(kwargs.pop("substeps", 1))
        if kwargs:
            raise TypeError(f"unknown scenario kwargs: {sorted(kwargs)}")
        world = World(batch_dim, device, dt=0.2, substeps=substeps)
        self.escorts, self.obstacles = [], []

        def is_escort(e):
            return e.name.startswith("escort")

        def is_payload(e):
            return e.name == "payload"

        def is_obstacle(e):
            return e.name.startswith("obstacle")

        for i in range(self.n_escorts):
            lidars = [Lidar(world, n_rays=self.n_beams, max_range=MAX_RANGE, entity_filter=f, render=False)
                      for f in (is_escort, is_payload, is_obstacle)]
            agent = Agent(name=f"escort_{i}", shape=Sphere(radius=0.5), collide=True, sensors=lidars,
                          u_multiplier=1.0)
            world.add_agent(agent)
            self.escorts.append(agent)
        self.payload = Landmark(name="payload", shape=Sphere(radius=1.5), movable=True, collide=True)
        world.add_landmark(self.payload)
        for j in range(self.n_obstacles):
            lm = Landmark(name=f"obstacle_{j}", shape=Sphere(radius=0.5), movable=True, collide=True)
            world.add_landmark(lm)
            self.obstacles.append(lm)
        self.movers = [self.payload] + self.obstacles
        self.speeds = torch.tensor([0.25] + [0.77] * self.n_obstacles, device=device)
        self.script_vel = torch.zeros(batch_dim, len(self.movers), 2, device=device)
        self.zero_reward = torch.zeros(batch_dim, device=device)
        self.never_done = torch.zeros(batch_dim, dtype=torch.bool, device=device)
        return world

    def reset_world_at(self, env_index: int = None):
        B = self.world.batch_dim
        dev = self.world.device
        rows = B if env_index is None else 1
        half = WORLD / 2
        pp = (torch.rand(rows, 2, device=dev) - 0.5) * WORLD
        self.payload.set_pos(pp if env_index is None else pp[0], batch_index=env_index)
        for agent in self.escorts:
            r = 2.5 + torch.rand(rows, 1, device=dev)
            a = 2 * math.pi * torch.rand(rows, 1, device=dev)
            p = pp + r * torch.cat([torch.cos(a), torch.sin(a)], dim=1)
            p = torch.remainder(p + half, WORLD) - half
            agent.set_pos(p if env_index is None else p[0], batch_index=env_index)
            agent.set_vel(torch.zeros_like(p) if env_index is None else torch.zeros(2, device=dev),
                          batch_index=env_index)
        for lm in self.obstacles:
            # uniform, at least 4.6 m from the payload (rejection by pushing out radially)
            p = (torch.rand(rows, 2, device=dev) - 0.5) * WORLD
            d = p - pp
            n = torch.linalg.vector_norm(d, dim=1, keepdim=True).clamp_min(1e-6)
            p = torch.where(n < 4.6, pp + d / n * 4.6, p)
            p = torch.remainder(p + half, WORLD) - half
            lm.set_pos(p if env_index is None else p[0], batch_index=env_index)
        ang = 2 * math.pi * torch.rand(rows, len(self.movers), device=dev)
        vel = torch.stack([torch.cos(ang), torch.sin(ang)], dim=-1) * self.speeds[None, :, None]
        if env_index is None:
            self.script_vel[:] = vel
        else:
            self.script_vel[env_index] = vel[0]

    def pre_step(self):
        for j, lm in enumerate(self.movers):
            lm.set_vel(self.script_vel[:, j], batch_index=None)

    def post_step(self):
        half = WORLD / 2
        for e in self.escorts + self.movers:
            e.set_pos(torch.remainder(e.state.pos + half, WORLD) - half, batch_index=None)

    def observation(self, agent: Agent):
        return torch.cat([lidar.measure() for lidar in agent.sensors], dim=-1)

    def reward(self, agent: Agent):
        return self.zero_reward

    def done(self):
        return self.never_done
