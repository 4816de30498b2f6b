"""PPO building blocks as pure functions (the loop lives in ``escort_agent/train.py``).

Rollout layout: every escort *slot* is one row. With ``B`` envs and ``E`` slots, a rollout of
``T`` steps is ``(T, N)`` with ``N = B * E`` (``obs[t].reshape(B * E, H, C)``); every escort
receives the team reward. Row ``n`` at step ``t`` is the transition ``(o_t, a_t, r_t, o_{t+1})``:

``valid[t, n]``
    the slot held an escort that acted at ``t`` (``env.active`` *before* the step, and the env not
    idle). Invalid entries get zero advantage and return and are masked out of the loss.
``dones[t, n]`` (terminated)
    the episode ended at this transition by goal or collision: no bootstrap.
``truncs[t, n]`` (truncated or left)
    the row's episode ended without termination: the time limit, or the escort was removed
    mid-episode. Bootstrapped from ``next_values[t]``, which the caller sets to ``V(final obs)``.
``next_values[t, n]``
    ``V(o_{t+1})`` of the *same* episode: ``values[t+1]`` inside an episode, the value of the
    rollout's last observation at ``t = T-1``, ``V(info["final_obs"])`` at an env truncation; for
    an escort that left it is ``V(info["final_obs"])`` as well (the env returns the leaver's last observation; without
    one, :func:`next_values_from` falls back to ``values[t]``). Ignored where ``dones``.

Episode boundaries are explicit: the GAE recursion is cut after every step with
``dones | truncs`` and before every invalid step, so an advantage never leaks from one episode
(or one escort occupying a slot) into the one before it, whatever the rollout ordering.
:func:`episode_flags` derives ``valid/dones/truncs`` from the env's masks.

Advantage normalisation happens inside :func:`ppo_loss` (``norm_adv=True``, per minibatch, over
the valid entries, population std + 1e-8 -- CleanRL normalises per minibatch too). Value
normalisation (optional) uses :class:`RunningNorm` on the returns: the critic then predicts
normalised returns; denormalise its outputs before GAE and normalise returns before the loss.
"""

from __future__ import annotations

from typing import Any, Optional, Union

import numpy as np
import torch
from torch import Tensor

ArrayLike = Union[np.ndarray, Tensor]


def _as_float(x: ArrayLike, like: ArrayLike) -> ArrayLike:
    if isinstance(like, Tensor):
        t = torch.as_tensor(x, device=like.device)
        return t.to(like.dtype)
    return np.asarray(x).astype(np.asarray(like).dtype if np.asarray(like).dtype.kind == "f"
                                else np.float32, copy=False)


def _where(cond: ArrayLike, x: ArrayLike) -> ArrayLike:
    """``x`` where ``cond`` else exact 0 (NaN-safe, unlike multiplying by a mask)."""
    if isinstance(x, Tensor):
        return torch.where(cond, x, torch.zeros_like(x))
    return np.where(cond, x, 0).astype(x.dtype, copy=False)


def _zeros_like(x: ArrayLike) -> ArrayLike:
    return torch.zeros_like(x) if isinstance(x, Tensor) else np.zeros_like(x)


def compute_gae(rewards: ArrayLike, values: ArrayLike, next_values: ArrayLike, dones: ArrayLike,
                truncs: ArrayLike, gamma: float, lam: float,
                valid: Optional[ArrayLike] = None) -> tuple[ArrayLike, ArrayLike]:
    """Generalised advantage estimation over ``(T, N)`` rows: ``(advantages, returns)``.

    ``delta_t = r_t + gamma * (1 - done_t) * next_values_t - values_t``;
    ``A_t = delta_t + gamma * lam * (1 - (done_t | trunc_t)) * A_{t+1}`` with ``A_T = 0``;
    ``returns = A + values``; both are 0 where ``valid`` is false, and an invalid step cuts the
    recursion (so a row whose escort disappears without ``truncs`` set is bootstrapped from
    ``next_values`` as a truncation). Works on numpy arrays or torch tensors (same type out).
    """
    if isinstance(rewards, Tensor):
        rewards = rewards if rewards.is_floating_point() else rewards.float()
    else:
        rewards = np.asarray(rewards)
        rewards = rewards if rewards.dtype.kind == "f" else rewards.astype(np.float32)
    values = _as_float(values, rewards)
    next_values = _as_float(next_values, rewards)
    if rewards.ndim != 2:
        raise ValueError(f"rewards must be (T, N), got shape {tuple(rewards.shape)}")
    for name, arr in (("values", values), ("next_values", next_values), ("dones", dones),
                      ("truncs", truncs), ("valid", valid)):
        if arr is not None and tuple(arr.shape) != tuple(rewards.shape):
            raise ValueError(f"{name} must have the shape of rewards {tuple(rewards.shape)}, "
                             f"got {tuple(arr.shape)}")
    not_done = 1.0 - _as_float(dones, rewards)
    # cont[t] = 1 where the recursion may carry A_{t+1} back into A_t (no episode boundary)
    cont = not_done * (1.0 - _as_float(truncs, rewards))
    next_values = _where(not_done > 0, next_values)  # ignored (possibly garbage) at terminations
    vmask = None
    if valid is not None:
        vmask = _as_float(valid, rewards)
        keep = vmask > 0  # invalid entries may hold non-finite garbage: exact zeros instead
        rewards, values, next_values = _where(keep, rewards), _where(keep, values), _where(keep, next_values)
    delta = rewards + gamma * next_values - values
    adv = _zeros_like(delta)
    last = _zeros_like(delta[0])
    for t in range(delta.shape[0] - 1, -1, -1):
        last = delta[t] + gamma * lam * cont[t] * last
        if vmask is not None:
            last = last * vmask[t]  # an invalid step has A = 0 and cuts the recursion
        adv[t] = last
    return adv, adv + values


def next_values_from(values: ArrayLike, last_values: ArrayLike,
                     boot_mask: Optional[ArrayLike] = None,
                     boot_values: Optional[ArrayLike] = None) -> ArrayLike:
    """``next_values[t] = values[t+1]``, ``next_values[T-1] = last_values``, then
    ``boot_values`` where ``boot_mask`` (e.g. ``V(final_obs)`` at truncations). Entries with
    ``boot_mask`` and no ``boot_values`` fall back to ``values[t]`` (an escort that left)."""
    if isinstance(values, Tensor):
        nv = torch.cat([values[1:], torch.as_tensor(last_values, dtype=values.dtype,
                                                     device=values.device)[None]], 0)
        if boot_mask is not None:
            bm = torch.as_tensor(boot_mask, device=values.device).bool()
            bv = values if boot_values is None else torch.as_tensor(boot_values, dtype=values.dtype,
                                                                     device=values.device)
            nv = torch.where(bm, bv, nv)
        return nv
    values = np.asarray(values)
    nv = np.concatenate([values[1:], np.asarray(last_values, values.dtype)[None]], 0)
    if boot_mask is not None:
        bv = values if boot_values is None else np.asarray(boot_values, values.dtype)
        nv = np.where(np.asarray(boot_mask, bool), bv, nv).astype(values.dtype, copy=False)
    return nv


def episode_flags(active: np.ndarray, next_active: np.ndarray, env_terminated: np.ndarray,
                  env_truncated: np.ndarray, env_done: Optional[np.ndarray] = None,
                  idle: Optional[np.ndarray] = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """One env step's row flags ``(valid, dones, truncs)``, each ``(B, E)`` bool.

    ``active``: ``env.active`` before the step; ``next_active``: after it (for an env that
    auto-reset, the new episode's mask -- irrelevant, its rows end anyway); ``env_terminated``,
    ``env_truncated``, ``env_done`` (B,) from ``step``; ``idle`` (B,) envs that did not step.
    An escort active before and inactive after, in an env that did not finish, left: truncation.
    """
    active = np.asarray(active, bool)
    valid = active.copy()
    if idle is not None:
        valid &= ~np.asarray(idle, bool)[:, None]
    term = np.asarray(env_terminated, bool)[:, None]
    trunc = np.asarray(env_truncated, bool)[:, None]
    done_env = (term | trunc) if env_done is None else np.asarray(env_done, bool)[:, None]
    dones = valid & term
    left = valid & ~np.asarray(next_active, bool) & ~done_env
    truncs = valid & ~dones & (trunc | left | (done_env & ~term))
    return valid, dones, truncs


# =========================================================================== loss

def masked_mean(x: Tensor, mask: Optional[Tensor]) -> Tensor:
    """Mean over ``mask`` (all entries if ``None``); 0 when nothing is selected."""
    if mask is None:
        return x.mean()
    m = mask.bool()
    return torch.where(m, x, torch.zeros_like(x)).sum() / m.sum().clamp(min=1)


def normalize_advantages(adv: Tensor, mask: Optional[Tensor] = None, eps: float = 1e-8) -> Tensor:
    """``(adv - mean) / (std + eps)`` over the masked entries (population std); masked-out -> 0."""
    mean = masked_mean(adv, mask)
    var = masked_mean((adv - mean) ** 2, mask)
    out = (adv - mean) / (var.sqrt() + eps)
    return out if mask is None else torch.where(mask.bool(), out, torch.zeros_like(out))


def ppo_loss(new_logp: Tensor, old_logp: Tensor, adv: Tensor, new_values: Tensor,
             old_values: Tensor, returns: Tensor, entropy: Tensor, *, clip_coef: float = 0.2,
             vf_coef: float = 0.5, ent_coef: float = 0.0, clip_vloss: bool = True,
             vf_clip_coef: Optional[float] = None, mask: Optional[Tensor] = None,
             norm_adv: bool = True, pg_coef: float = 1.0) -> tuple[Tensor, dict[str, float]]:
    """CleanRL's PPO objective over a minibatch of samples (all ``(M,)``; ``entropy`` may be a scalar).

    ``loss = pg_coef * (pg_loss - ent_coef * entropy) + vf_coef * v_loss`` (``pg_coef = 0``: a
    critic-only update, e.g. the critic warm-up before fine-tuning) with
    ``pg_loss = mean(max(-A r, -A clip(r, 1-c, 1+c)))``, ``r = exp(new_logp - old_logp)``,
    ``v_loss = 0.5 * mean(max((v - R)^2, (v_old + clip(v - v_old, -c_v, c_v) - R)^2))`` when
    ``clip_vloss`` (``c_v = vf_clip_coef or clip_coef``), else ``0.5 * mean((v - R)^2)``.
    Means are over ``mask``. ``norm_adv``: normalise ``adv`` here, over the masked entries.
    Stats (floats): loss, pg_loss, v_loss, entropy, approx_kl (``mean((r - 1) - log r)``),
    old_approx_kl (``mean(-log r)``), clipfrac (``mean(|r - 1| > c)``), n (samples used).
    """
    if mask is not None:
        mask = mask.bool()
    if norm_adv:
        adv = normalize_advantages(adv, mask)
    logratio = new_logp - old_logp
    if mask is not None:  # keep garbage in masked entries from producing inf * 0
        logratio = torch.where(mask, logratio, torch.zeros_like(logratio))
    ratio = logratio.exp()
    pg1 = -adv * ratio
    pg2 = -adv * torch.clamp(ratio, 1.0 - clip_coef, 1.0 + clip_coef)
    pg_loss = masked_mean(torch.max(pg1, pg2), mask)

    v_unclipped = (new_values - returns) ** 2
    if clip_vloss:
        c_v = clip_coef if vf_clip_coef is None else vf_clip_coef
        v_clipped = old_values + torch.clamp(new_values - old_values, -c_v, c_v)
        v_loss = 0.5 * masked_mean(torch.max(v_unclipped, (v_clipped - returns) ** 2), mask)
    else:
        v_loss = 0.5 * masked_mean(v_unclipped, mask)

    ent = entropy.mean() if (entropy.dim() == 0 or mask is None) else masked_mean(entropy, mask)
    loss = pg_coef * (pg_loss - ent_coef * ent) + vf_coef * v_loss

    with torch.no_grad():
        approx_kl = masked_mean((ratio - 1.0) - logratio, mask)
        old_approx_kl = masked_mean(-logratio, mask)
        clipfrac = masked_mean(((ratio - 1.0).abs() > clip_coef).to(ratio.dtype), mask)
        n = int(mask.sum()) if mask is not None else int(ratio.numel())
    stats = {"loss": float(loss.detach()), "pg_loss": float(pg_loss.detach()),
             "v_loss": float(v_loss.detach()), "entropy": float(ent.detach()),
             "approx_kl": float(approx_kl), "old_approx_kl": float(old_approx_kl),
             "clipfrac": float(clipfrac), "n": n}
    return loss, stats


def gaussian_kl(mean: Tensor, log_std: Tensor, ref_mean: Tensor, ref_log_std: Tensor) -> Tensor:
    """``KL(N(mean, std) || N(ref_mean, ref_std))`` of diagonal Gaussians, summed over the last
    axis: ``sum(log(ref_std / std) + (std^2 + (mean - ref_mean)^2) / (2 ref_std^2) - 1/2)``.
    ``mean``, ``ref_mean``: ``(M, D)``; ``log_std``, ``ref_log_std``: ``(D,)`` or ``(M, D)``. -> ``(M,)``."""
    var, ref_var = torch.exp(2.0 * log_std), torch.exp(2.0 * ref_log_std)
    kl = ref_log_std - log_std + (var + (mean - ref_mean) ** 2) / (2.0 * ref_var) - 0.5
    return kl.sum(-1)


def explained_variance(y_pred: ArrayLike, y_true: ArrayLike, mask: Optional[ArrayLike] = None) -> float:
    """``1 - Var[y - y_pred] / Var[y]`` over the masked entries (nan if ``Var[y] == 0``)."""
    yp = np.asarray(y_pred.detach().cpu() if isinstance(y_pred, Tensor) else y_pred, np.float64)
    yt = np.asarray(y_true.detach().cpu() if isinstance(y_true, Tensor) else y_true, np.float64)
    if mask is not None:
        m = np.asarray(mask.cpu() if isinstance(mask, Tensor) else mask, bool)
        yp, yt = yp[m], yt[m]
    var_y = np.var(yt) if yt.size else 0.0
    return float("nan") if var_y == 0 else float(1.0 - np.var(yt - yp) / var_y)


# =========================================================================== running statistics

class RunningNorm:
    """Running mean / variance (Chan et al. parallel update, float64) for returns or values.

    ``update(x)`` folds in a batch (any shape, optional boolean ``mask``); ``normalize(x)`` is
    ``(x - mean) / sqrt(var + eps)`` (``center=False``: divide only, like reward scaling);
    ``denormalize`` inverts it. Accepts and returns numpy arrays or torch tensors.
    """

    def __init__(self, shape: tuple[int, ...] = (), eps: float = 1e-8, clip: Optional[float] = None,
                 center: bool = True) -> None:
        self.mean = np.zeros(shape, np.float64)
        self.var = np.ones(shape, np.float64)
        self.count = 0.0
        self.eps, self.clip, self.center = eps, clip, center
        self.shape = tuple(shape)

    @property
    def std(self) -> np.ndarray:
        return np.sqrt(self.var + self.eps)

    def update(self, x: ArrayLike, mask: Optional[ArrayLike] = None) -> None:
        arr = np.asarray(x.detach().cpu() if isinstance(x, Tensor) else x, np.float64)
        if mask is not None:
            m = np.asarray(mask.cpu() if isinstance(mask, Tensor) else mask, bool)
            arr = arr[m]
        arr = arr.reshape((-1,) + self.shape)
        n = arr.shape[0]
        if n == 0:
            return
        b_mean, b_var = arr.mean(0), arr.var(0)
        if self.count == 0:
            self.mean, self.var, self.count = b_mean, b_var, float(n)
            return
        tot = self.count + n
        delta = b_mean - self.mean
        m2 = self.var * self.count + b_var * n + delta ** 2 * self.count * n / tot
        self.mean = self.mean + delta * n / tot
        self.var = m2 / tot
        self.count = tot

    def _apply(self, x: ArrayLike, fn: Any) -> ArrayLike:
        if isinstance(x, Tensor):
            mean = torch.as_tensor(self.mean, dtype=x.dtype, device=x.device)
            std = torch.as_tensor(self.std, dtype=x.dtype, device=x.device)
        else:
            x = np.asarray(x)
            dt = x.dtype if x.dtype.kind == "f" else np.float32
            mean, std = self.mean.astype(dt), self.std.astype(dt)
        if not self.center:
            mean = mean * 0
        return fn(x, mean, std)

    def normalize(self, x: ArrayLike) -> ArrayLike:
        def f(x: Any, mean: Any, std: Any) -> Any:
            y = (x - mean) / std
            if self.clip is not None:
                y = y.clamp(-self.clip, self.clip) if isinstance(y, Tensor) else np.clip(y, -self.clip, self.clip)
            return y
        return self._apply(x, f)

    def denormalize(self, y: ArrayLike) -> ArrayLike:
        return self._apply(y, lambda y, mean, std: y * std + mean)

    def state_dict(self) -> dict[str, Any]:
        return {"mean": self.mean.tolist(), "var": self.var.tolist(), "count": self.count,
                "eps": self.eps, "clip": self.clip, "center": self.center, "shape": list(self.shape)}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.shape = tuple(state.get("shape", self.shape))
        self.mean = np.asarray(state["mean"], np.float64).reshape(self.shape)
        self.var = np.asarray(state["var"], np.float64).reshape(self.shape)
        self.count = float(state["count"])
        self.eps = float(state.get("eps", self.eps))
        self.clip = state.get("clip", self.clip)
        self.center = bool(state.get("center", self.center))
