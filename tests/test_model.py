"""escort_agent.model: shapes, costs, circular padding, Gaussian maths, init."""

from __future__ import annotations

import math

import pytest
import torch

from escort_agent.cost import count_macs
from escort_agent.model import (ARCHS, LOG_STD_MAX, LOG_STD_MIN, CompactActorCritic, PaperActorCritic,
                                bounded_mean, build_model, clip_norm, gaussian_entropy, gaussian_log_prob)
from escort_sim.config import SimConfig

torch.set_num_threads(1)

H, R = 3, 512
C = 3 * R


def _obs(b: int, seed: int = 0) -> torch.Tensor:
    g = torch.Generator().manual_seed(seed)
    return torch.rand((b, H, C), generator=g)


@pytest.fixture(scope="module")
def models():
    torch.manual_seed(0)
    return {a: build_model(a) for a in ARCHS}


@pytest.mark.parametrize("arch", ARCHS)
def test_shapes(models, arch):
    m = models[arch]
    obs = _obs(4)
    mean, log_std = m.forward_actor(obs)
    assert mean.shape == (4, 2) and log_std.shape == (2,)
    assert m.value(obs).shape == (4,)
    mean2, log_std2, v2 = m(obs)
    assert torch.allclose(mean, mean2) and torch.allclose(v2, m.value(obs))
    assert m.act_deterministic(obs).shape == (4, 2)
    a, logp, ent, v = m.get_action_and_value(obs)
    assert a.shape == (4, 2) and logp.shape == ent.shape == v.shape == (4,)
    _, logp2, _, _ = m.get_action_and_value(obs, a)
    assert torch.allclose(logp, logp2)
    assert torch.all(mean.abs() <= m.max_speed)
    with pytest.raises(ValueError, match="obs must have shape"):
        m.forward_actor(torch.zeros(4, H, C - 1))


def test_paper_layers_are_the_papers():
    m = PaperActorCritic()
    enc = m.actor_encoder
    assert (enc.conv1.in_channels, enc.conv1.out_channels, enc.conv1.kernel_size, enc.conv1.stride) == (3, 32, (10,), (1,))
    assert (enc.conv2.in_channels, enc.conv2.out_channels, enc.conv2.kernel_size) == (32, 64, (10,))
    assert (enc.pool1.kernel_size, enc.pool1.stride) == (5, 5)
    # 1536 -conv10-> 1527 -pool5-> 305 -conv10-> 296 -pool5-> 59
    assert enc.flat_dim == 64 * 59 and enc.fc.out_features == 512
    assert m.actor_head.in_features == 512 and m.actor_head.out_features == 2
    assert m.critic_head.out_features == 1
    assert m.critic_encoder is not None and m.critic_encoder is not m.actor_encoder  # separate towers


def test_macs_and_compact_is_20x_cheaper(models):
    tower = 1527 * 32 * 3 * 10 + 296 * 64 * 32 * 10 + 64 * 59 * 512
    paper = count_macs(models["paper"])
    assert paper["actor"] == tower + 512 * 2
    assert paper["critic"] == tower + 512 * 1
    assert paper["total"] == paper["actor"] + paper["critic"]
    compact = count_macs(models["compact"])
    assert compact["total"] < compact["actor"] + compact["critic"]  # shared trunk runs once
    assert paper["total"] / compact["total"] >= 20
    assert paper["actor"] / compact["actor"] >= 10
    sep = count_macs(CompactActorCritic(separate_critic=True))
    assert sep["total"] == sep["actor"] + sep["critic"]


def _roll_beams(obs: torch.Tensor, k: int) -> torch.Tensor:
    """Rotate every 512-beam scan of (B, H, 3R) by k beams."""
    b = obs.shape[0]
    return torch.roll(obs.reshape(b, H, 3, R), k, dims=-1).reshape(b, H, C)


@pytest.mark.parametrize("k,stride", [(5, 2), (3, 2), (3, 1), (1, 1)])
def test_circular_conv_equals_the_builtin_circular_padding(k, stride):
    """The cat-padded conv is the same arithmetic as nn.Conv1d(padding_mode="circular"): equal
    outputs and equal gradients (inputs and weights), and the same parameter names."""
    import torch.nn as nn

    from escort_agent.model import CircularConv1d

    torch.manual_seed(1)
    ref = nn.Conv1d(9, 16, k, stride=stride, padding=k // 2, padding_mode="circular")
    new = CircularConv1d(9, 16, k, stride=stride)
    new.load_state_dict(ref.state_dict())
    assert list(new.state_dict()) == list(ref.state_dict())
    x1 = torch.rand(7, 9, 32, generator=torch.Generator().manual_seed(2), requires_grad=True)
    x2 = x1.detach().clone().requires_grad_(True)
    y1, y2 = ref(x1), new(x2)
    assert torch.equal(y1, y2)
    w = torch.rand(y1.shape, generator=torch.Generator().manual_seed(3))
    g1 = torch.autograd.grad((y1 * w).sum(), [x1, *ref.parameters()])
    g2 = torch.autograd.grad((y2 * w).sum(), [x2, *new.parameters()])
    for a, b in zip(g1, g2):
        assert torch.allclose(a, b, rtol=0, atol=1e-6)
    with pytest.raises(ValueError, match="odd"):
        CircularConv1d(9, 16, 4)


def test_min_pool_and_circular_equivariance(models):
    enc = models["compact"].actor_encoder
    obs = torch.ones(1, H, C)
    obs[0, 2, 2 * R + 5] = 0.25  # newest scan, obstacle channel, beam 5 -> sector 1
    sec = enc.sectors(obs)
    assert sec.shape == (1, 9, R // 4)
    assert sec[0, 8, 1] == pytest.approx(0.75) and sec.sum() == pytest.approx(0.75)
    obs = _obs(2, seed=3)
    with torch.no_grad():
        # one min-pool sector (4 beams) -> the pooled map rotates by one sector
        assert torch.equal(enc.sectors(_roll_beams(obs, 4)), torch.roll(enc.sectors(obs), 1, -1))
        # the first (stride 2, circular) conv: 8 beams -> its feature map rotates by one
        conv1 = enc.convs[0]
        f0 = conv1(enc.sectors(obs))
        f1 = conv1(enc.sectors(_roll_beams(obs, 8)))
        assert torch.allclose(f1, torch.roll(f0, 1, -1), atol=1e-6)
        # wrap-around: rotating by a full turn is the identity, and -8 works like +8
        f2 = conv1(enc.sectors(_roll_beams(obs, -8)))
        assert torch.allclose(f2, torch.roll(f0, -1, -1), atol=1e-6)


def test_gaussian_maths():
    g = torch.Generator().manual_seed(1)
    mean = torch.randn(5, 2, generator=g)
    log_std = torch.tensor([0.3, -0.7])
    a = torch.randn(5, 2, generator=g)
    ref = torch.distributions.Normal(mean, log_std.exp())
    assert torch.allclose(gaussian_log_prob(a, mean, log_std), ref.log_prob(a).sum(-1), atol=1e-5)
    assert torch.allclose(gaussian_entropy(log_std), ref.entropy().sum(-1)[0], atol=1e-5)


@pytest.mark.parametrize("arch", ARCHS)
def test_init(models, arch):
    m = models[arch]
    assert torch.equal(m.log_std.detach(), torch.zeros(2))  # std 1 m/s
    with torch.no_grad():
        mean, _ = m.forward_actor(_obs(64))
    assert float(mean.abs().max()) < 0.3  # small final actor layer: ~0 m/s at init
    with torch.no_grad():
        m.log_std.fill_(10.0)
        assert float(m.clamped_log_std().max()) == LOG_STD_MAX
        m.log_std.fill_(-10.0)
        assert float(m.clamped_log_std().min()) == LOG_STD_MIN
        m.log_std.zero_()


def test_act_deterministic_clips_norm():
    m = CompactActorCritic()
    with torch.no_grad():
        m.actor_head[-1].weight.mul_(1000)
        m.actor_head[-1].bias.fill_(5.0)
    with torch.no_grad():
        act = m.act_deterministic(_obs(16))
    assert float(torch.linalg.vector_norm(act, dim=-1).max()) <= 3.0 + 1e-5
    v = torch.tensor([[3.0, 4.0], [0.3, 0.4], [0.0, 0.0]])
    assert torch.allclose(clip_norm(v, 3.0), torch.tensor([[1.8, 2.4], [0.3, 0.4], [0.0, 0.0]]))


def test_centralised_critic_and_separate_trunk():
    m = CompactActorCritic(critic_extra_dim=5, separate_critic=True)
    obs, extra = _obs(3), torch.randn(3, 5)
    assert m.value(obs, extra).shape == (3,)
    with pytest.raises(ValueError, match="extra"):
        m.value(obs)
    # the actor does not depend on the extra features and its trunk is not the critic's
    _, _, v = m(obs, extra)
    v.sum().backward()
    assert all(p.grad is None for p in m.actor_encoder.parameters())
    assert m.critic_encoder is not None
    p = PaperActorCritic(critic_extra_dim=2)
    assert p.value(obs, torch.zeros(3, 2)).shape == (3,)


def test_gradients_flow_through_ppo_call():
    m = CompactActorCritic()
    a, logp, ent, v = m.get_action_and_value(_obs(8))
    (logp.mean() + ent.mean() + v.mean()).backward()
    assert m.log_std.grad is not None and torch.isfinite(m.log_std.grad).all()
    assert all(p.grad is not None for p in m.actor_encoder.parameters())


def test_build_model_from_cfg_and_kwargs_roundtrip():
    cfg = SimConfig().replace(**{"lidar.n_beams": 256, "lidar.history": 2, "escorts.max_speed": 2.0})
    m = build_model("compact", cfg=cfg)
    assert m.obs_shape == (2, 768) and m.max_speed == 2.0
    assert m.forward_actor(torch.rand(2, 2, 768))[0].shape == (2, 2)
    m2 = build_model(m.arch, **m.kwargs)
    m2.load_state_dict(m.state_dict())
    with pytest.raises(ValueError, match="unknown arch"):
        build_model("resnet")


def test_bf16_autocast_runs():
    m = CompactActorCritic()
    with torch.no_grad(), torch.autocast("cpu", dtype=torch.bfloat16):
        mean, log_std, v = m(_obs(8))
    assert torch.isfinite(mean.float()).all() and torch.isfinite(v.float()).all()


def _payload_world(b: int, seed: int) -> torch.Tensor:
    """Scans with a payload blob (a 40-beam arc at a random bearing, moving across the three
    steps), a few obstacle returns and another escort: what an escort sees near the payload."""
    g = torch.Generator().manual_seed(seed)
    obs = torch.ones(b, H, C)
    for i in range(b):
        centre = int(torch.randint(0, R, (1,), generator=g))
        for h in range(H):
            for d in range(-20, 20):
                obs[i, h, R + (centre + 2 * h + d) % R] = 0.3 + 0.005 * abs(d)
            hits = torch.rand(R, generator=g) < 0.05
            obs[i, h, 2 * R:] = torch.where(hits, torch.rand(R, generator=g), obs[i, h, 2 * R:])
            obs[i, h, (centre + 150) % R] = 0.5
    return obs


def _rotate(v: torch.Tensor, a: float) -> torch.Tensor:
    c, s = math.cos(a), math.sin(a)
    return torch.stack((c * v[:, 0] - s * v[:, 1], s * v[:, 0] + c * v[:, 1]), dim=-1)


def test_canonical_frame_is_rotation_equivariant():
    """canonical=True: rotating the world by whole sectors (4 beams) rotates the mean action by
    the same angle and leaves the value unchanged; the plain net has no such property."""
    torch.manual_seed(0)
    canon, plain = CompactActorCritic(canonical=True), CompactActorCritic()
    with torch.no_grad():
        for m in (canon, plain):  # a head that is not ~0 at init
            m.actor_head[-1].weight.mul_(30.0)
    obs = _payload_world(3, seed=1)
    with torch.no_grad():
        mean, _, value = canon(obs)
        pmean, _, _ = plain(obs)
        assert mean.norm(dim=-1).min() > 0.1
        for sectors in (1, 7, 64, 127):
            a = sectors * 2.0 * math.pi / (R // 4)
            m2, _, v2 = canon(_roll_beams(obs, 4 * sectors))
            assert torch.allclose(m2, _rotate(mean, a), atol=1e-5), sectors
            assert torch.allclose(v2, value, atol=1e-5)
            p2, _, _ = plain(_roll_beams(obs, 4 * sectors))
            assert not torch.allclose(p2, _rotate(pmean, a), atol=1e-2)
        # the canonical input looks at the payload from sector 0 (the nearest payload sector is there)
        xc, frame = canon.actor_encoder.canonicalize(canon.prepare(obs))
        assert torch.allclose(frame.norm(dim=-1), torch.ones(3))
        near = xc[:, canon.actor_encoder.payload_row].argmax(-1)
        assert all(min(int(k), R // 4 - int(k)) <= 1 for k in near), near


def test_canonical_bearing_of_a_known_payload():
    """The payload straight along +y (beams 384-387, bearing pi/2) is sector k = 96: the frame
    rotates by 96 sectors = 3 pi / 2. Canonical sector 0 looks along -x (beam 0 looks at -pi),
    so the canonical "towards the payload" (-1, 0) becomes the world's (0, 1)."""
    enc = CompactActorCritic(canonical=True).actor_encoder
    obs = torch.ones(1, H, C)
    obs[0, :, R + 384:R + 388] = 0.4
    xc, frame = enc.canonicalize(enc.sectors(obs))
    assert torch.allclose(frame, torch.tensor([[0.0, -1.0]]), atol=1e-6)
    towards = bounded_mean(torch.tensor([[-10.0, 0.0]]), frame, 3.0)
    assert torch.allclose(towards, torch.tensor([[0.0, 3.0]]), atol=1e-5)
    assert xc[0, enc.payload_row, 0] == pytest.approx(0.6) and xc[0, enc.payload_row, 1:].sum() == 0.0
    # no payload in range: a fixed frame, no NaN
    xc, frame = enc.canonicalize(enc.sectors(torch.ones(1, H, C)))
    assert torch.isfinite(frame).all() and torch.isfinite(xc).all()


def test_canonical_scripts_rebuilds_and_keeps_state_dict_keys():
    torch.manual_seed(2)
    canon = CompactActorCritic(canonical=True)
    assert canon.kwargs["canonical"] is True and "canonical" not in CompactActorCritic().kwargs
    assert set(canon.state_dict()) == set(CompactActorCritic().state_dict())  # buffers are not saved
    again = build_model("compact", **canon.kwargs)
    again.load_state_dict(canon.state_dict())
    obs = _payload_world(4, seed=5)
    with torch.no_grad():
        want = canon.act_deterministic(obs)
        assert torch.equal(again.act_deterministic(obs), want)
        scripted = torch.jit.script(canon.actor_module())
        assert torch.allclose(scripted(obs), canon.forward_actor(obs)[0], atol=1e-6)
        x = canon.prepare(obs)
        assert torch.equal(canon.actor_module().prepared(x), canon.actor_module()(obs))
