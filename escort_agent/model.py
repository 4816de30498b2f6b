"""Actor-critic networks for the escort policy (one policy shared by every escort).

Input: one escort's observation ``(B, H, C)`` float32, ``H = lidar.history`` scans (oldest first),
``C = 3 * n_beams``, each row ``[escorts | payload | obstacles]`` as ``range / max_range`` with
1.0 = no return (:mod:`escort_sim.observation`). Output: a diagonal Gaussian over the world-frame
velocity ``(vx, vy)`` in m/s and a scalar value.

Two architectures share one interface (:class:`ActorCriticBase`):

``PaperActorCritic`` (``arch="paper"``)
    Exactly the paper's network, once for the actor and once for the critic (no sharing): the
    observation is a ``H x 1 x C`` image, i.e. a Conv1d with ``H`` input channels over the
    ``C = 1536`` concatenated beams: Conv1d(H, 32, k=10) ReLU, MaxPool(5, 5), Conv1d(32, 64, k=10)
    ReLU, MaxPool(5, 5), flatten (64 x 59), Linear 512 ReLU, head (actor: 2, critic: 1).
    About 9.5 M multiply-accumulates per tower per sample.

``CompactActorCritic`` (``arch="compact"``, the default)
    The ``(H, 3 * R)`` observation is viewed as ``(3H, R)``: 9 channels (time x scan kind) over
    the R = 512 beams; each scan is min-pooled over sectors of ``pool`` = 4 beams (the minimum
    keeps the nearest return, so no obstacle disappears) to 128 sectors and turned into a
    *proximity* ``1 - range`` (0 = nothing within range); then Conv1d layers with circular
    padding (the scan is a ring: beam 0 and beam R-1 are neighbours) 9->32 k5 s2, 32->32 k5 s2,
    32->64 k3 s2, flatten (64 x 16), Linear 256 ReLU, and small heads (actor 256->64->2,
    critic 256(+extra)->64->1). The trunk is shared by actor and critic unless
    ``separate_critic=True``. ~0.65 M MACs per sample for actor and critic together, ~29x fewer
    than the paper pair (:func:`escort_agent.cost.count_macs`). ``critic_extra_dim > 0`` makes a centralised critic
    that also receives privileged state features (:mod:`escort_sim.privileged`), first through
    their own MLP (``extra_dim -> extra_hidden -> extra_hidden``, ReLU) and then concatenated
    with the LiDAR features; the actor stays LiDAR-only.

    ``canonical=True`` (``train.canonical``) reads the scans in the payload's frame: the pooled
    sectors are rotated so that the sector nearest the newest payload scan's circular mean
    bearing comes first (:meth:`CompactEncoder.canonicalize`), the network runs on that, and its
    mean action is rotated back to the world frame; the value sees the canonical features only.
    Rotating the world by whole sectors (4 beams, 2.8 degrees) then rotates the action by the
    same angle and leaves the value unchanged, exactly: the policy need not learn the same
    behaviour once per heading. Same observation, action and exported interface.

Action parameterisation (the CleanRL continuous-action recipe, with a bounded mean):
    ``mean = max_speed * tanh(raw_mean)`` per component (m/s), ``std = exp(log_std)`` with a
    state-independent ``log_std`` parameter (2,) in m/s units, initialised to ``log(1.0)``
    (std 1 m/s, a third of the speed limit) and clamped to ``[LOG_STD_MIN, LOG_STD_MAX]`` when
    used. A training action is sampled ``a ~ N(mean, std)`` with no squashing; its log-prob is
    that of the unclipped sample (stored in the rollout), and the *env* clips the norm to
    ``max_speed``. The deterministic action (:meth:`ActorCriticBase.act_deterministic`, the
    exported policy) is ``mean`` with its norm clipped to ``max_speed`` like the env does.

Init (CleanRL): orthogonal weights, gain sqrt(2) for hidden layers, 0.01 for the last actor
layer (so the initial mean is ~0 m/s), 1.0 for the value head; zero biases.
"""

from __future__ import annotations

import math
from typing import Any, Optional

import torch
import torch.nn.functional as F
from torch import Tensor, nn

ARCHS = ("compact", "paper")
LOG_STD_MIN = -5.0
"""std >= 0.0067 m/s."""
LOG_STD_MAX = 1.5
"""std <= 4.5 m/s."""
_LOG_SQRT_2PI = 0.5 * math.log(2.0 * math.pi)


def layer_init(layer: nn.Module, std: float = math.sqrt(2.0), bias: float = 0.0) -> nn.Module:
    """CleanRL's init: orthogonal weight with gain ``std``, constant bias."""
    nn.init.orthogonal_(layer.weight, std)
    nn.init.constant_(layer.bias, bias)
    return layer


def clip_norm(actions: Tensor, max_speed: float) -> Tensor:
    """Scale each ``(..., 2)`` velocity down so that its norm is at most ``max_speed``."""
    norm = torch.linalg.vector_norm(actions, dim=-1, keepdim=True)
    scale = torch.clamp(max_speed / torch.clamp(norm, min=1e-12), max=1.0)
    return actions * scale


class ActorMean(nn.Module):
    """``obs (B, H, C) -> mean (B, 2)`` in m/s (``max_speed * tanh``); what gets exported."""

    def __init__(self, encoder: nn.Module, head: nn.Module, max_speed: float) -> None:
        super().__init__()
        self.encoder = encoder
        self.head = head
        self.max_speed = float(max_speed)
        self.frame_cols = int(getattr(encoder, "frame_cols", 0))

    def _readout(self, feat: Tensor) -> Tensor:
        feat, frame = split_frame(feat, self.frame_cols)
        return bounded_mean(self.head(feat), frame, self.max_speed)

    def forward(self, obs: Tensor) -> Tensor:
        return self._readout(self.encoder(obs))

    def prepared(self, x: Tensor) -> Tensor:
        """The same from the encoder's prepared input (``encoder.prepare(obs)``)."""
        return self._readout(self.encoder.encode(x))


def split_frame(feat: Tensor, frame_cols: int) -> tuple[Tensor, Optional[Tensor]]:
    """``(B, F + frame_cols)`` encoder output -> ``(features (B, F), frame (B, 2) or None)``."""
    if frame_cols == 0:
        return feat, None
    n = feat.shape[1] - frame_cols
    return feat[:, :n], feat[:, n:]


def bounded_mean(raw: Tensor, frame: Optional[Tensor], max_speed: float) -> Tensor:
    """``max_speed * tanh(raw)`` per component ``(B, 2)``; with ``frame (B, 2) = (cos a, sin a)``
    the result is then rotated by ``a`` (a canonical-frame mean back to the world frame)."""
    u = max_speed * torch.tanh(raw)
    if frame is None:
        return u
    c, s = frame[:, 0], frame[:, 1]
    return torch.stack((c * u[:, 0] - s * u[:, 1], s * u[:, 0] + c * u[:, 1]), dim=-1)


class ActorCriticBase(nn.Module):
    """Common interface and Gaussian-policy maths; subclasses build the four parts.

    ``actor_encoder (B,H,C) -> (B,F)``, ``actor_head (B,F) -> (B,2)``, ``critic_encoder``
    (``None`` = share the actor's), ``critic_head (B, F' + critic_extra_dim) -> (B,1)``.
    """

    arch: str = ""

    def __init__(self, *, actor_encoder: nn.Module, actor_head: nn.Module,
                 critic_encoder: Optional[nn.Module], critic_head: nn.Module,
                 max_speed: float, log_std_init: float, critic_extra_dim: int,
                 history: int, n_beams: int, kwargs: dict[str, Any],
                 extra_encoder: Optional[nn.Module] = None) -> None:
        super().__init__()
        self.extra_encoder = extra_encoder
        """Optional MLP over the privileged features before they join the critic head."""
        self.actor_encoder = actor_encoder
        self.actor_head = actor_head
        self.critic_encoder = critic_encoder
        self.critic_head = critic_head
        self.log_std = nn.Parameter(torch.full((2,), float(log_std_init)))
        self.max_speed = float(max_speed)
        self.critic_extra_dim = int(critic_extra_dim)
        self.history = int(history)
        self.n_beams = int(n_beams)
        self.obs_shape = (self.history, 3 * self.n_beams)
        self.frame_cols = int(getattr(actor_encoder, "frame_cols", 0))
        """Trailing ``(cos, sin)`` columns of the encoder's features (the canonical frame), or 0."""
        self.kwargs = dict(kwargs)
        """Constructor arguments: ``build_model(model.arch, **model.kwargs)`` rebuilds it."""

    # ----------------------------------------------------------------- pieces
    @property
    def shared_trunk(self) -> bool:
        return self.critic_encoder is None

    def _check_obs(self, obs: Tensor) -> None:
        if obs.dim() != 3 or tuple(obs.shape[1:]) != self.obs_shape:
            raise ValueError(f"obs must have shape (B, {self.obs_shape[0]}, {self.obs_shape[1]}), "
                             f"got {tuple(obs.shape)}")

    def _critic_in(self, feat: Tensor, extra: Optional[Tensor]) -> Tensor:
        feat = split_frame(feat, self.frame_cols)[0]  # the value is rotation invariant: it does not see the frame
        if self.critic_extra_dim > 0:
            if extra is None:
                raise ValueError(f"this critic needs extra features (B, {self.critic_extra_dim})")
            if extra.shape != (feat.shape[0], self.critic_extra_dim):
                raise ValueError(f"extra must have shape ({feat.shape[0]}, {self.critic_extra_dim}), "
                                 f"got {tuple(extra.shape)}")
            extra = extra.to(feat.dtype)
            if self.extra_encoder is not None:
                extra = self.extra_encoder(extra)
            return torch.cat([feat, extra.to(feat.dtype)], dim=-1)
        if extra is not None:
            raise ValueError("extra features given but the model has critic_extra_dim=0")
        return feat

    def _mean(self, feat: Tensor) -> Tensor:
        # the small heads run in fp32 even under bf16 autocast: PPO's probability ratios need
        # log-probs that do not depend on bf16 rounding of the action mean
        with torch.autocast("cpu", enabled=False):
            feat, frame = split_frame(feat.float(), self.frame_cols)
            return bounded_mean(self.actor_head(feat), frame, self.max_speed)

    def _value(self, critic_in: Tensor) -> Tensor:
        with torch.autocast("cpu", enabled=False):
            return self.critic_head(critic_in.float()).squeeze(-1)

    def clamped_log_std(self) -> Tensor:
        return torch.clamp(self.log_std, LOG_STD_MIN, LOG_STD_MAX)

    # ----------------------------------------------------------------- prepared inputs
    # Training stores ``prepare(obs)`` in its rollout buffer (the compact net's min-pooled
    # proximity sectors are 4x smaller than the raw scans and need no gradient), then runs the
    # ``*_prepared`` methods; the exported actor runs the same maths from the raw observation.
    @property
    def input_shape(self) -> tuple[int, ...]:
        """Shape of one prepared input (``prepare(obs)[0]``)."""
        return tuple(self.actor_encoder.input_shape)

    def prepare(self, obs: Tensor) -> Tensor:
        """``obs (B,H,C) -> (B, *input_shape)``: the parameter-free first stage of the encoders."""
        self._check_obs(obs)
        with torch.no_grad():
            return self.actor_encoder.prepare(obs)

    def _check_prepared(self, x: Tensor) -> None:
        if tuple(x.shape[1:]) != self.input_shape:
            raise ValueError(f"prepared input must have shape (B, {self.input_shape}), got {tuple(x.shape)}")

    def forward_prepared(self, x: Tensor, extra: Optional[Tensor] = None) -> tuple[Tensor, Tensor, Tensor]:
        """:meth:`forward` from ``prepare(obs)``."""
        self._check_prepared(x)
        fa = self.actor_encoder.encode(x)
        fc = fa if self.critic_encoder is None else self.critic_encoder.encode(x)
        value = self._value(self._critic_in(fc, extra))
        return self._mean(fa), self.clamped_log_std(), value

    def value_prepared(self, x: Tensor, extra: Optional[Tensor] = None) -> Tensor:
        """:meth:`value` from ``prepare(obs)``."""
        self._check_prepared(x)
        enc = self.actor_encoder if self.critic_encoder is None else self.critic_encoder
        return self._value(self._critic_in(enc.encode(x), extra))

    # ----------------------------------------------------------------- public interface
    def forward_actor(self, obs: Tensor) -> tuple[Tensor, Tensor]:
        """``obs (B,H,C) -> (mean (B,2) m/s, log_std (2,))``."""
        self._check_obs(obs)
        return self._mean(self.actor_encoder(obs)), self.clamped_log_std()

    def value(self, obs: Tensor, extra: Optional[Tensor] = None) -> Tensor:
        """``obs (B,H,C)`` (+ ``extra (B, critic_extra_dim)``) ``-> (B,)``."""
        return self.value_prepared(self.prepare(obs), extra)

    def forward(self, obs: Tensor, extra: Optional[Tensor] = None) -> tuple[Tensor, Tensor, Tensor]:
        """Actor and critic in one pass (the shared trunk runs once): ``(mean, log_std, value)``."""
        return self.forward_prepared(self.prepare(obs), extra)

    def act_deterministic(self, obs: Tensor) -> Tensor:
        """The mean action with its norm clipped to ``max_speed`` (what the exported policy does)."""
        mean, _ = self.forward_actor(obs)
        return clip_norm(mean, self.max_speed)

    def get_action_and_value(self, obs: Tensor, action: Optional[Tensor] = None,
                             extra: Optional[Tensor] = None,
                             generator: Optional[torch.Generator] = None
                             ) -> tuple[Tensor, Tensor, Tensor, Tensor]:
        """CleanRL's call: ``(action (B,2), logp (B,), entropy (B,), value (B,))``.

        With ``action=None`` a new action is sampled (unclipped; the env clips the norm);
        otherwise the log-prob and entropy of the given actions are evaluated (the update).
        """
        mean, log_std, value = self.forward(obs, extra)
        std = torch.exp(log_std)
        if action is None:
            noise = torch.randn(mean.shape, generator=generator, dtype=mean.dtype, device=mean.device)
            action = mean + std * noise
        return action, gaussian_log_prob(action, mean, log_std), \
            gaussian_entropy(log_std).expand(mean.shape[0]), value

    def actor_module(self) -> ActorMean:
        """An ``nn.Module`` ``obs (B,H,C) -> mean (B,2)`` sharing this model's actor weights."""
        return ActorMean(self.actor_encoder, self.actor_head, self.max_speed)


def gaussian_log_prob(action: Tensor, mean: Tensor, log_std: Tensor) -> Tensor:
    """Diagonal Gaussian log-density summed over the action dims: ``(B,2) -> (B,)``."""
    z = (action - mean) * torch.exp(-log_std)
    return (-0.5 * z * z - log_std - _LOG_SQRT_2PI).sum(-1)


def gaussian_entropy(log_std: Tensor) -> Tensor:
    """Entropy of the diagonal Gaussian (a scalar: ``log_std`` is state-independent)."""
    return (log_std + 0.5 + _LOG_SQRT_2PI).sum()


# =========================================================================== paper network

def _paper_conv_len(c: int) -> int:
    n = c - 10 + 1          # conv k10
    n = (n - 5) // 5 + 1    # maxpool 5/5
    n = n - 10 + 1
    return (n - 5) // 5 + 1


class PaperEncoder(nn.Module):
    """The paper's tower up to the 512-unit layer: ``(B, H, C) -> (B, 512)``."""

    def __init__(self, history: int, c: int, hidden: int = 512) -> None:
        super().__init__()
        length = _paper_conv_len(c)
        if length < 1:
            raise ValueError(f"observation width {c} is too small for the paper network")
        self.conv1 = layer_init(nn.Conv1d(history, 32, kernel_size=10, stride=1))
        self.pool1 = nn.MaxPool1d(5, 5)
        self.conv2 = layer_init(nn.Conv1d(32, 64, kernel_size=10, stride=1))
        self.pool2 = nn.MaxPool1d(5, 5)
        self.fc = layer_init(nn.Linear(64 * length, hidden))
        self.flat_dim = 64 * length
        self.input_shape = (history, c)

    def prepare(self, obs: Tensor) -> Tensor:
        """The paper net takes the raw ``(B, H, C)`` scans."""
        return obs

    def encode(self, x: Tensor) -> Tensor:
        x = self.pool1(F.relu(self.conv1(x)))
        x = self.pool2(F.relu(self.conv2(x)))
        return F.relu(self.fc(torch.flatten(x, 1)))

    def forward(self, obs: Tensor) -> Tensor:
        return self.encode(self.prepare(obs))


class PaperActorCritic(ActorCriticBase):
    """The paper's separate actor and critic (same architecture, no shared weights)."""

    arch = "paper"

    def __init__(self, n_beams: int = 512, history: int = 3, max_speed: float = 3.0,
                 log_std_init: float = 0.0, critic_extra_dim: int = 0, hidden: int = 512) -> None:
        kwargs = dict(n_beams=n_beams, history=history, max_speed=max_speed, log_std_init=log_std_init,
                      critic_extra_dim=critic_extra_dim, hidden=hidden)
        c = 3 * n_beams
        super().__init__(
            actor_encoder=PaperEncoder(history, c, hidden),
            actor_head=layer_init(nn.Linear(hidden, 2), std=0.01),
            critic_encoder=PaperEncoder(history, c, hidden),
            critic_head=layer_init(nn.Linear(hidden + critic_extra_dim, 1), std=1.0),
            max_speed=max_speed, log_std_init=log_std_init, critic_extra_dim=critic_extra_dim,
            history=history, n_beams=n_beams, kwargs=kwargs)


# =========================================================================== compact network

class CircularConv1d(nn.Conv1d):
    """``nn.Conv1d(..., padding=k // 2, padding_mode="circular")`` with the wrap-around built by
    one ``torch.cat``: the same arithmetic (equal outputs and gradients, tests/test_model.py) and
    the same parameter names, but its backward takes views of the gradient where the built-in
    circular pad's slice-assignments allocate and fill a zero tensor per slice: one update step
    5-12% faster on a quiet 2-core machine (``bench/train_speed.py padding``; docs/performance.md,
    "The update against this CPU's peak, and the circular padding")."""

    def __init__(self, in_channels: int, out_channels: int, kernel_size: int, stride: int = 1) -> None:
        if kernel_size % 2 == 0:
            raise ValueError("compact conv kernels must be odd (symmetric circular padding)")
        super().__init__(in_channels, out_channels, kernel_size, stride=stride, padding=0)
        self.wrap = kernel_size // 2

    def forward(self, x: Tensor) -> Tensor:
        p = self.wrap
        if p > 0:
            x = torch.cat([x[..., -p:], x, x[..., :p]], -1)
        return F.conv1d(x, self.weight, self.bias, self.stride)


class CompactEncoder(nn.Module):
    """Min-pooled proximity scans -> circular Conv1d stack -> MLP: ``(B, H, C) -> (B, hidden)``."""

    def __init__(self, history: int, n_beams: int, pool: int = 4,
                 channels: tuple[int, ...] = (32, 32, 64), kernels: tuple[int, ...] = (5, 5, 3),
                 strides: tuple[int, ...] = (2, 2, 2), hidden: int = 256, canonical: bool = False) -> None:
        super().__init__()
        if n_beams % pool:
            raise ValueError(f"n_beams={n_beams} must be a multiple of pool={pool}")
        if not len(channels) == len(kernels) == len(strides):
            raise ValueError("channels, kernels and strides must have the same length")
        self.in_channels = 3 * history
        self.n_beams = n_beams
        self.pool = pool
        layers: list[nn.Module] = []
        c_in, length = self.in_channels, n_beams // pool
        for c_out, k, s in zip(channels, kernels, strides):
            layers += [layer_init(CircularConv1d(c_in, c_out, k, stride=s)), nn.ReLU()]
            c_in, length = c_out, (length + 2 * (k // 2) - k) // s + 1
        self.convs = nn.Sequential(*layers)
        self.flat_dim = c_in * length
        self.fc = layer_init(nn.Linear(self.flat_dim, hidden))
        self.out_dim = hidden
        self.input_shape = (self.in_channels, n_beams // pool)
        self.canonical = bool(canonical)
        self.frame_cols = 2 if canonical else 0
        n_sec = n_beams // pool
        # beam i looks at -pi + i 2 pi / n_beams and sector s holds beams pool s .. pool s + pool - 1,
        # so sector s's centre is at -pi + (s + centre_offset) * sector_step
        self.sector_step = 2.0 * math.pi / n_sec
        self.centre_offset = 0.5 * (pool - 1) / pool
        centre = -math.pi + (torch.arange(n_sec, dtype=torch.float64) + self.centre_offset) * self.sector_step
        self.payload_row = 3 * (history - 1) + 1  # the newest scan's payload channel
        self.register_buffer("sector_cos", torch.cos(centre).float(), persistent=False)
        self.register_buffer("sector_sin", torch.sin(centre).float(), persistent=False)
        self.register_buffer("sector_index", torch.arange(n_sec), persistent=False)

    def sectors(self, obs: Tensor) -> Tensor:
        """``(B, H, 3R) -> (B, 3H, R/pool)`` proximity ``1 - min(range in sector)``."""
        x = obs.reshape(obs.shape[0], self.in_channels, self.n_beams)
        x = -F.max_pool1d(-x, self.pool, self.pool)  # min-pool: keep the nearest return
        return 1.0 - x

    def prepare(self, obs: Tensor) -> Tensor:
        return self.sectors(obs)

    def canonicalize(self, x: Tensor) -> tuple[Tensor, Tensor]:
        """Rotate ``(B, 3H, S)`` sectors so that sector 0 looks at the payload; also ``(B, 2)``
        ``(cos a, sin a)`` of the rotation ``a = k * 2 pi / S`` that takes the canonical frame
        back to the world frame.

        k is the sector nearest to the circular mean bearing of the newest payload scan
        (proximity-weighted), so rotating the world by whole sectors shifts k by as many and
        leaves the canonical input unchanged. No payload in range: k = the sector of bearing 0."""
        p = x[:, self.payload_row, :].float()
        bearing = torch.atan2((p * self.sector_sin).sum(-1), (p * self.sector_cos).sum(-1))
        n = x.shape[-1]
        k = torch.remainder(torch.round((bearing + math.pi) / self.sector_step - self.centre_offset), n).long()
        idx = torch.remainder(self.sector_index.unsqueeze(0) + k.unsqueeze(1), n)
        xc = torch.gather(x, 2, idx.unsqueeze(1).expand(-1, x.shape[1], -1))
        a = k.to(p.dtype) * self.sector_step
        return xc, torch.stack((torch.cos(a), torch.sin(a)), dim=-1)

    def encode(self, x: Tensor) -> Tensor:
        """``(B, 3H, R/pool)`` proximity sectors -> ``(B, hidden)`` (``(B, hidden + 2)`` with the
        canonical frame's ``(cos, sin)`` appended when ``canonical``)."""
        frame: Optional[Tensor] = None
        if self.canonical:
            x, frame = self.canonicalize(x)
        h = F.relu(self.fc(torch.flatten(self.convs(x), 1)))
        return h if frame is None else torch.cat([h, frame.to(h.dtype)], dim=-1)

    def forward(self, obs: Tensor) -> Tensor:
        return self.encode(self.sectors(obs))


def _mlp_head(d_in: int, hidden: int, d_out: int, std: float) -> nn.Module:
    return nn.Sequential(layer_init(nn.Linear(d_in, hidden)), nn.ReLU(),
                         layer_init(nn.Linear(hidden, d_out), std=std))


class CompactActorCritic(ActorCriticBase):
    """The default cheap network (see the module docstring)."""

    arch = "compact"

    def __init__(self, n_beams: int = 512, history: int = 3, max_speed: float = 3.0,
                 log_std_init: float = 0.0, critic_extra_dim: int = 0, separate_critic: bool = False,
                 pool: int = 4, channels: tuple[int, ...] = (32, 32, 64),
                 kernels: tuple[int, ...] = (5, 5, 3), strides: tuple[int, ...] = (2, 2, 2),
                 hidden: int = 256, head_hidden: int = 64, extra_hidden: int = 128,
                 canonical: bool = False) -> None:
        kwargs = dict(n_beams=n_beams, history=history, max_speed=max_speed, log_std_init=log_std_init,
                      critic_extra_dim=critic_extra_dim, separate_critic=separate_critic, pool=pool,
                      channels=list(channels), kernels=list(kernels), strides=list(strides),
                      hidden=hidden, head_hidden=head_hidden, extra_hidden=extra_hidden)
        if canonical:  # only when set, so the kwargs (and metadata) of every earlier file stay as they were
            kwargs["canonical"] = True
        extra_enc: Optional[nn.Module] = None
        extra_out = critic_extra_dim
        if critic_extra_dim > 0 and extra_hidden > 0:
            extra_enc = nn.Sequential(layer_init(nn.Linear(critic_extra_dim, extra_hidden)), nn.ReLU(),
                                      layer_init(nn.Linear(extra_hidden, extra_hidden)), nn.ReLU())
            extra_out = extra_hidden

        def enc() -> CompactEncoder:
            return CompactEncoder(history, n_beams, pool, tuple(channels), tuple(kernels),
                                  tuple(strides), hidden, canonical)

        super().__init__(
            actor_encoder=enc(),
            actor_head=_mlp_head(hidden, head_hidden, 2, std=0.01),
            critic_encoder=enc() if separate_critic else None,
            critic_head=_mlp_head(hidden + extra_out, head_hidden, 1, std=1.0),
            max_speed=max_speed, log_std_init=log_std_init, critic_extra_dim=critic_extra_dim,
            history=history, n_beams=n_beams, kwargs=kwargs, extra_encoder=extra_enc)


# =========================================================================== factory and costs

def build_model(arch: str = "compact", cfg: Any = None, **kw: Any) -> ActorCriticBase:
    """``build_model("compact"|"paper", cfg=SimConfig(), **overrides)``.

    With ``cfg`` the observation size and speed come from it (``lidar.n_beams``, ``lidar.history``,
    ``SimConfig.agent_max_speed``: ``escorts.max_speed``, or ``payload.speed`` when the payload is the
    agent) unless given in ``kw``.
    """
    if cfg is not None:
        kw.setdefault("n_beams", cfg.lidar.n_beams)
        kw.setdefault("history", cfg.lidar.history)
        kw.setdefault("max_speed", cfg.agent_max_speed)
    if arch == "compact":
        return CompactActorCritic(**kw)
    if arch == "paper":
        return PaperActorCritic(**kw)
    raise ValueError(f"unknown arch {arch!r}: expected one of {', '.join(ARCHS)}")
