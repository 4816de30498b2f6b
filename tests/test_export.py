"""escort_agent.export / escort_agent.policy: TorchScript parity, metadata, validation errors."""

from __future__ import annotations

import json
import os
from types import SimpleNamespace

import numpy as np
import pytest
import torch

from escort_agent.export import META_FILE, export_policy, export_untrained, make_metadata, quiet_jit
from escort_agent.model import ARCHS, build_model
from escort_agent.policy import LoadedPolicy, PolicyError, TorchPolicyController, load_policy
from escort_sim.config import SimConfig, config_hash, to_dict
from escort_sim.observation import CHANNELS, OBS_LAYOUT

torch.set_num_threads(1)

CFG = SimConfig()
H, C = CFG.lidar.history, 3 * CFG.lidar.n_beams


def _model(arch: str):
    torch.manual_seed(1)
    m = build_model(arch, cfg=CFG)
    with torch.no_grad():  # make actions non-trivial (and some above max_speed before the clip)
        head = m.actor_head if arch == "paper" else m.actor_head[-1]
        head.weight.mul_(300.0)
    return m.eval()


@pytest.fixture(scope="module", params=ARCHS)
def exported(request, tmp_path_factory):
    arch = request.param
    m = _model(arch)
    path = tmp_path_factory.mktemp(arch) / "sub" / "policy.pt"
    meta = export_policy(m, path, cfg=CFG, arch=arch, trained=True, train_steps=1234,
                         extra={"run": "unit-test"})
    return arch, m, str(path), meta


def _obs(n: int, seed: int = 0) -> np.ndarray:
    return np.random.default_rng(seed).random((n, H, C), dtype=np.float32)


def test_parity_batch_and_single(exported):
    arch, m, path, _ = exported
    pol = load_policy(path, CFG)
    obs = _obs(64)
    with torch.no_grad():
        ref = m.act_deterministic(torch.from_numpy(obs)).numpy()
    out = pol.act(obs)
    assert out.shape == (64, 2) and out.dtype == np.float32
    assert np.abs(out - ref).max() <= 1e-5
    assert np.linalg.norm(ref, axis=-1).max() > 0.5  # the test is not trivially about zeros
    assert np.linalg.norm(out, axis=-1).max() <= CFG.escorts.max_speed + 1e-5
    single = pol.act(obs[3])
    assert single.shape == (2,) and np.abs(single - ref[3]).max() <= 1e-5


def test_runs_single_threaded_under_inference_mode(exported):
    _, m, path, _ = exported
    pol = load_policy(path, CFG)
    old = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        with torch.inference_mode():
            out = pol.module(torch.from_numpy(_obs(5, seed=2)))
            one = pol.module(torch.from_numpy(_obs(1, seed=2)[0]))
    finally:
        torch.set_num_threads(old)
    assert out.shape == (5, 2) and one.shape == (2,)
    assert torch.allclose(out[0], one, atol=1e-4)  # batch-size dependent rounding
    with pytest.raises(Exception, match="obs must have shape"):
        pol.module(torch.zeros(2, H, C - 3))


def test_metadata_round_trip(exported):
    arch, m, path, meta = exported
    pol = load_policy(path, CFG)
    assert pol.warnings == []
    md = pol.meta
    assert md == json.loads(json.dumps(meta))
    assert md["format"] == 1 and md["arch"] == arch and md["trained"] is True and md["train_steps"] == 1234
    assert md["n_beams"] == 512 and md["max_range"] == 8.0 and md["history"] == 3 and md["max_speed"] == 3.0
    assert md["channels"] == list(CHANNELS) and md["obs_layout"] == OBS_LAYOUT
    assert md["config_hash"] == config_hash(CFG) and md["config"] == to_dict(CFG)
    assert md["extra"] == {"run": "unit-test"} and md["created"].endswith("+00:00")
    rebuilt = build_model(arch, **md["model_kwargs"])  # the metadata is enough to rebuild the net
    assert rebuilt.obs_shape == m.obs_shape and rebuilt.kwargs == m.kwargs
    assert not [f for f in os.listdir(os.path.dirname(path)) if f.startswith(".tmp_policy_")]


def test_untrained_export_is_labelled(tmp_path):
    path = tmp_path / "untrained.pt"
    export_untrained(path, CFG, "compact")
    pol = load_policy(path)
    assert pol.meta["trained"] is False and pol.trained is False and pol.meta["train_steps"] == 0
    assert "UNTRAINED" in pol.meta["extra"]["note"]
    assert pol.act(_obs(2)).shape == (2, 2)


def test_missing_file(tmp_path):
    path = tmp_path / "nope" / "policy.pt"
    with pytest.raises(PolicyError, match="not found") as ei:
        load_policy(path, CFG)
    assert str(path) in str(ei.value)
    with pytest.raises(PolicyError, match="not a file"):
        load_policy(tmp_path, CFG)


def test_corrupt_file(tmp_path):
    path = tmp_path / "garbage.pt"
    path.write_bytes(np.random.default_rng(0).bytes(2048))
    with pytest.raises(PolicyError, match="corrupt") as ei:
        load_policy(path, CFG)
    assert str(path) in str(ei.value)


class _Const(torch.nn.Module):
    def __init__(self, width: int) -> None:
        super().__init__()
        self.width = width

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        if obs.dim() == 2:
            return torch.zeros(self.width)
        return torch.zeros(obs.size(0), self.width)


def _save_script(path, module, meta=None):
    with quiet_jit():
        scripted = torch.jit.script(module)
        extra = {} if meta is None else {META_FILE: json.dumps(meta)}
        torch.jit.save(scripted, str(path), _extra_files=extra)


def test_missing_metadata(tmp_path):
    path = tmp_path / "bare.pt"
    _save_script(path, _Const(2))
    with pytest.raises(PolicyError, match="no escort_policy.json metadata"):
        load_policy(path, CFG)


def test_bad_metadata(tmp_path):
    path = tmp_path / "bad.pt"
    with quiet_jit():
        torch.jit.save(torch.jit.script(_Const(2)), str(path), _extra_files={META_FILE: "{not json"})
    with pytest.raises(PolicyError, match="not valid JSON"):
        load_policy(path, CFG)
    meta = make_metadata(CFG, "compact", trained=True, train_steps=1)
    del meta["n_beams"]
    _save_script(path, _Const(2), meta)
    with pytest.raises(PolicyError, match="lacks n_beams"):
        load_policy(path, CFG)
    meta = make_metadata(CFG, "compact", trained=True, train_steps=1)
    meta["format"] = 99
    _save_script(path, _Const(2), meta)
    with pytest.raises(PolicyError, match="format"):
        load_policy(path, CFG)


def test_wrong_output_shape(tmp_path):
    path = tmp_path / "wrong.pt"
    _save_script(path, _Const(3), make_metadata(CFG, "compact", trained=True, train_steps=1))
    with pytest.raises(PolicyError, match=r"returns \(2, 3\).*expected \(2, 2\)"):
        load_policy(path, CFG)
    # ... but a well-formed constant module passes
    _save_script(path, _Const(2), make_metadata(CFG, "compact", trained=True, train_steps=1))
    assert isinstance(load_policy(path, CFG), LoadedPolicy)


def test_mismatch_and_physics_warning(exported):
    _, _, path, _ = exported
    other = CFG.replace(**{"lidar.n_beams": 256})
    with pytest.raises(PolicyError, match=r"does not match.*lidar\.n_beams: policy 512, config 256"):
        load_policy(path, other)
    with pytest.raises(PolicyError, match="escorts.max_speed"):
        load_policy(path, CFG.replace(**{"escorts.max_speed": 2.0}))
    with pytest.raises(PolicyError, match="lidar.max_range"):
        load_policy(path, CFG.lidar.__class__(max_range=10.0))  # a LidarConfig works too
    pol = load_policy(path, CFG.replace(**{"obstacles.count": 30}))
    assert len(pol.warnings) == 1 and "obstacles.count: trained with 50, now 30" in pol.warnings[0]


def test_export_rejects_inconsistent_model(tmp_path):
    m = build_model("compact", cfg=CFG)
    with pytest.raises(ValueError, match="observation shape"):
        export_policy(m, tmp_path / "x.pt", cfg=CFG.replace(**{"lidar.n_beams": 256}), arch="compact",
                      trained=False, train_steps=0)
    with pytest.raises(ValueError, match="arch"):
        export_policy(m, tmp_path / "x.pt", cfg=CFG, arch="paper", trained=False, train_steps=0)


def test_controller_runs_active_escorts_only(exported):
    _, _, path, _ = exported
    pol = load_policy(path, CFG)
    b, e = 3, 4
    obs = np.random.default_rng(5).random((b, e, H, C), dtype=np.float32)
    active = np.array([[1, 0, 1, 0], [0, 0, 0, 0], [1, 1, 1, 1]], bool)
    env = SimpleNamespace(active=active, idle=np.array([False, False, True]))
    out = TorchPolicyController(pol, chunk_size=1)(obs, env)
    assert out.shape == (b, e, 2) and out.dtype == np.float32
    assert np.all(out[~active] == 0) and np.all(out[2] == 0)  # inactive slots and idle envs
    np.testing.assert_allclose(out[0, [0, 2]], pol.act(obs[0, [0, 2]]), atol=1e-4)  # batch-size dependent rounding
    full = TorchPolicyController(pol, chunk_size=4096)(obs, SimpleNamespace(active=active))
    np.testing.assert_allclose(full[active], pol.act(obs[active]), atol=1e-4)  # batch-size dependent rounding
    np.testing.assert_allclose(full[0], out[0], atol=1e-4)  # batch-size dependent rounding
    assert TorchPolicyController(path, cfg=CFG)(obs, None).shape == (b, e, 2)


def test_team_size_is_not_a_config_difference(tmp_path):
    from escort_agent.export import export_untrained
    from escort_agent.policy import load_policy
    from escort_sim.config import SimConfig

    trained = SimConfig().replace(**{"escorts.count": 3, "escorts.max_count": 3})
    export_untrained(tmp_path / "p.pt", trained)
    assert load_policy(tmp_path / "p.pt", SimConfig().replace(**{"escorts.count": 5})).warnings == []
    warns = load_policy(tmp_path / "p.pt", SimConfig().replace(**{"obstacles.fluctuation_std": 2.0})).warnings
    assert len(warns) == 1 and "obstacles.fluctuation_std" in warns[0] and "max_count" not in warns[0]


def test_escort_eval_runs_a_policy_file_and_rejects_a_bad_one(tmp_path, capsys):
    """``escort-eval --controller PATH`` (escort_agent.eval_cli, the console script): the policy
    is loaded where the torch code lives; a corrupt file is a clear message and exit code 2."""
    from escort_agent import eval_cli

    path = tmp_path / "p.pt"
    export_untrained(path, SimConfig())
    argv = ["--controller", str(path), "--escorts", "2", "--obstacles", "5", "--episodes", "2",
            "--json", "--no-progress", "--set", "episode.max_steps=20", "--set", "payload.goal_distance=1.0"]
    assert eval_cli.main(argv) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["controller"]["name"] == "policy" and out["controller"]["path"] == str(path)
    assert out["episodes"] == 2 and out["controller"]["meta"]["trained"] is False
    bad = tmp_path / "corrupt.pt"
    bad.write_bytes(b"not a torchscript archive")
    assert eval_cli.main(["--controller", str(bad), "--episodes", "1", "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert "corrupt.pt" in err and "Traceback" not in err
