"""benchmarks/omnisafe_compare.py without OmniSafe: the actor adapter and the config mapping.

OmniSafe itself runs in a virtual environment of its own (examples/omnisafe_cmdp.py); here a checkpoint in
the layout OmniSafe's ``Logger.torch_save`` writes (``pi``: the ``GaussianLearningActor``'s state dict,
``obs_normalizer``: the ``Normalizer``'s buffers) is made with torch alone.
"""

from __future__ import annotations

import numpy as np
import pytest
import torch

from benchmarks.omnisafe_compare import OmniSafePolicy, checkpoints, held_out, omnisafe_cfgs


def _checkpoint(path, seed=0, clip=5.0):
    """A checkpoint as OmniSafe 0.5.0 saves one: ``mean`` an MLP 8-64-64-3 (tanh), ``log_std``, the normaliser."""
    g = torch.Generator().manual_seed(seed)
    mean = torch.nn.Sequential(torch.nn.Linear(8, 64), torch.nn.Tanh(), torch.nn.Linear(64, 64), torch.nn.Tanh(),
                               torch.nn.Linear(64, 3))
    with torch.no_grad():
        for p in mean.parameters():
            p.copy_(torch.randn(p.shape, generator=g))
    pi = {f"mean.{k}": v for k, v in mean.state_dict().items()}
    pi["log_std"] = torch.full((3,), -0.7)
    norm = {"_mean": torch.randn(8, generator=g), "_sumsq": torch.ones(8), "_var": torch.ones(8),
            "_std": torch.rand(8, generator=g) + 0.5, "_count": torch.tensor(1000), "_clip": clip * torch.ones(8)}
    torch.save({"pi": pi, "obs_normalizer": norm}, path)
    return mean, norm


def test_the_adapter_is_the_actors_mean_on_the_normalised_observation(tmp_path):
    mean, norm = _checkpoint(tmp_path / "epoch-3.pt")
    policy = OmniSafePolicy(tmp_path / "epoch-3.pt")
    rng = np.random.default_rng(1)
    obs = rng.normal(scale=4.0, size=(200, 8)).astype(np.float32)
    raw = []
    for o in obs:
        x = torch.clamp((torch.as_tensor(o) - norm["_mean"]) / norm["_std"], -5.0, 5.0)
        with torch.no_grad():
            raw.append(mean(x).numpy())
        got, state = policy.predict(o)
        assert state is None and got.dtype == np.float32 and got.shape == (3,)
        assert np.array_equal(got, np.clip(raw[-1], -1.0, 1.0))  # bit for bit, OmniSafe's float32 arithmetic
    raw = np.array(raw)
    assert (np.abs(raw) > 1).any() and (np.abs(raw) < 1).any()  # the clip to [-1, 1]^3 was exercised both ways
    # the normaliser's clip is applied: an observation far out gives the same action as one at the clip
    far = norm["_mean"].numpy() + 1e3 * norm["_std"].numpy()
    edge = norm["_mean"].numpy() + 5.0 * norm["_std"].numpy()
    assert np.array_equal(policy.predict(far)[0], policy.predict(edge.astype(np.float32))[0])
    assert policy.action_kind == "unit" and policy.hold == 10
    with pytest.raises(ValueError, match="deterministic"):
        policy.predict(obs[0], deterministic=False)


def test_checkpoints_are_ordered_by_epoch_and_held_out_runs_in_our_stack(tmp_path):
    (tmp_path / "torch_save").mkdir()
    for n in (0, 25, 100, 50):
        _checkpoint(tmp_path / "torch_save" / f"epoch-{n}.pt", seed=n)
    assert [e for e, _ in checkpoints(tmp_path)] == [0, 25, 50, 100]
    res = held_out(OmniSafePolicy(checkpoints(tmp_path)[-1][1]), [100_000, 100_001])
    assert res["episodes"] == 2 and res["steps"] > 0 and np.isfinite(res["mean_return"])
    assert res["cost_per_episode"] == res["violating_steps"] / 2


def test_the_config_mapping_takes_train_py_s_defaults():
    from train import TrainConfig

    cfg = TrainConfig()
    c = omnisafe_cfgs(600_000, "/tmp/x", 25)
    algo, lag, model = c["algo_cfgs"], c["lagrange_cfgs"], c["model_cfgs"]
    assert algo["steps_per_epoch"] == cfg.n_envs * cfg.n_steps == 2048
    assert (algo["update_iters"], algo["batch_size"], algo["gamma"], algo["cost_gamma"], algo["lam"], algo["clip"]) == (
        cfg.n_epochs, cfg.batch_size, cfg.gamma, cfg.gamma, cfg.gae_lambda, cfg.clip_range)
    assert (lag["cost_limit"], lag["lagrangian_multiplier_init"], lag["lambda_lr"]) == (
        cfg.cost_limit, cfg.lagrangian_init, cfg.lagrangian_lr) == (5.0, 0.001, 0.035)
    assert model["actor"]["hidden_sizes"] == list(cfg.net_arch) and model["actor"]["lr"] == cfg.learning_rate
    assert not model["linear_lr_decay"] and not algo["kl_early_stop"] and not algo["use_critic_norm"]
    assert algo["obs_normalize"] and c["env_cfgs"]["hold"] == cfg.hold and not c["env_cfgs"]["shield"]
    assert c["env_cfgs"]["start_view"] == cfg.start_view and c["train_cfgs"]["torch_threads"] == 1
