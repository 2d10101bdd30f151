"""Model files: loading runs no code from them unless asked; the model's records are honoured or refused; the
plain SB3 and rl-zoo3 layouts load."""

from __future__ import annotations

import base64
import io
import json
import pickle
import warnings
import zipfile
from collections import OrderedDict

import numpy as np
import pytest

from agents.model_io import UnsafeModelFileError, load_ppo_zip, save_vecnormalize
from agents.ppo import LoadOptions, ModelConfigMismatchWarning, load_policy, model_files
from slider_gym.config import SliderConfig

HOLD = 10


class Payload:
    """Unpickling this writes ``marker``: the stand-in for a hostile file's code."""

    def __init__(self, marker):
        self.marker = str(marker)

    def __reduce__(self):
        return exec, (f"open({self.marker!r}, 'w').write('ran')",)


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    """A tiny PPO trained 64 steps under VecNormalize on the training stack, saved as train.py exports it."""
    from stable_baselines3 import PPO
    from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize

    from experiments.training import make_train_env

    out = tmp_path_factory.mktemp("tiny")
    venv = VecNormalize(DummyVecEnv([make_train_env(True, HOLD)]), gamma=0.99)
    model = PPO("MlpPolicy", venv, n_steps=64, batch_size=64, n_epochs=1, seed=0, device="cpu",
                policy_kwargs=dict(net_arch=[8]))
    model.learn(64)
    model.save(out / "m.zip")
    venv.training = False
    venv.save(str(out / "m_vecnormalize.pkl"))
    save_vecnormalize(venv, out / "stats.json")
    meta = {"config": {"hold": HOLD, "normalize": True}, "env_config": SliderConfig().to_dict()}
    return {"dir": out, "meta": meta, "obs": np.random.default_rng(0).normal(size=(50, 8)).astype(np.float32)}


def _project(tmp_path, tiny, meta=None, stats="json"):
    """A train.py layout of the tiny model in tmp_path (stem m): zip, metadata, statistics as ``stats``."""
    files = model_files(tmp_path / "m")
    files["zip"].write_bytes((tiny["dir"] / "m.zip").read_bytes())
    files["json"].write_text(json.dumps(meta or tiny["meta"]))
    if stats == "json":
        files["vecnormalize"].write_bytes((tiny["dir"] / "stats.json").read_bytes())
    elif stats == "pkl":
        files["vecnormalize_pkl"].write_bytes((tiny["dir"] / "m_vecnormalize.pkl").read_bytes())
    return files


def _actions(agent, obs):
    return np.stack([agent.predict(o)[0] for o in obs])


def _rewrite_zip(src, dst, edit_data=None, replace=None):
    """Copy the SB3 zip ``src`` to ``dst`` with its data JSON edited and some entries' bytes replaced."""
    with zipfile.ZipFile(src) as zin, zipfile.ZipFile(dst, "w") as zout:
        for name in zin.namelist():
            raw = zin.read(name)
            if name == "data" and edit_data is not None:
                data = json.loads(raw)
                edit_data(data)
                raw = json.dumps(data).encode()
            if replace and name in replace:
                raw = replace[name]
            zout.writestr(name, raw)


def _payload_b64(marker):
    return base64.b64encode(pickle.dumps(Payload(marker))).decode()


# --- nothing runs ---------------------------------------------------------------------------------------------

def test_the_project_layout_loads_without_pickle_and_acts_as_the_pickled_one(tmp_path, tiny):
    files = _project(tmp_path, tiny)
    safe = load_policy(files["zip"], config=SliderConfig())
    legacy_dir = tmp_path / "legacy"
    legacy_dir.mkdir()
    legacy = load_policy(_project(legacy_dir, tiny, stats="pkl")["zip"], options=LoadOptions(allow_pickle=True))
    assert safe.hold == HOLD and safe.action_kind == "unit"
    assert np.array_equal(_actions(safe, tiny["obs"]), _actions(legacy, tiny["obs"]))
    assert np.array_equal(safe.vec_normalize.obs_rms.var, legacy.vec_normalize.obs_rms.var)


def test_a_pickled_vecnormalize_beside_the_model_is_refused_and_never_run(tmp_path, tiny):
    marker = tmp_path / "ran"
    files = _project(tmp_path, tiny, stats=None)
    files["vecnormalize_pkl"].write_bytes(pickle.dumps(Payload(marker)))
    with pytest.raises(UnsafeModelFileError, match="allow-pickle") as err:
        load_policy(files["zip"])
    assert "convert_model" in str(err.value) and "runs code" in str(err.value)
    assert not marker.exists()
    with pytest.raises(ValueError):  # the opt-in is the one way the payload runs (then it is no VecNormalize)
        load_policy(files["zip"], options=LoadOptions(allow_pickle=True))
    assert marker.exists()


@pytest.mark.parametrize("key", ["lr_schedule", "clip_range", "observation_space", "action_space", "policy_class",
                                 "ep_info_buffer", "_last_obs"])
def test_a_payload_in_a_pickled_zip_entry_never_runs(tmp_path, tiny, key):
    marker = tmp_path / "ran"

    def poison(data):
        data[key][":serialized:"] = _payload_b64(marker)  # the plain-text description stays as it was

    _rewrite_zip(tiny["dir"] / "m.zip", tmp_path / "p.zip", poison)
    model, _ = load_ppo_zip(tmp_path / "p.zip")
    reference, _ = load_ppo_zip(tiny["dir"] / "m.zip")
    assert not marker.exists()
    assert np.array_equal(model.predict(tiny["obs"], deterministic=True)[0],
                          reference.predict(tiny["obs"], deterministic=True)[0])
    try:  # the opt-in: SB3's own loader unpickles the entry, so the payload runs (and may then fail)
        load_ppo_zip(tmp_path / "p.zip", allow_pickle=True)
    except Exception:  # noqa: BLE001, S110
        pass
    assert marker.exists()


def test_an_unknown_pickled_zip_entry_is_refused(tmp_path, tiny):
    marker = tmp_path / "ran"

    def add(data):
        data["helper"] = {":type:": "<class 'object'>", ":serialized:": _payload_b64(marker)}

    _rewrite_zip(tiny["dir"] / "m.zip", tmp_path / "p.zip", add)
    with pytest.raises(UnsafeModelFileError, match="'helper'"):
        load_ppo_zip(tmp_path / "p.zip")
    assert not marker.exists()


@pytest.mark.parametrize("entry", ["policy.pth", "policy.optimizer.pth", "pytorch_variables.pth"])
def test_a_pickle_in_a_pth_entry_never_runs_even_with_the_opt_in(tmp_path, tiny, entry):
    import torch

    marker = tmp_path / "ran"
    buf = io.BytesIO()
    torch.save({"weights": Payload(marker)}, buf)
    _rewrite_zip(tiny["dir"] / "m.zip", tmp_path / "p.zip", replace={entry: buf.getvalue()})
    for allow in (False, True):  # SB3 reads every .pth with torch.load(weights_only=True)
        with pytest.raises(ValueError, match="p.zip"):
            load_ppo_zip(tmp_path / "p.zip", allow_pickle=allow)
    assert not marker.exists()
    torch.load(io.BytesIO(buf.getvalue()), weights_only=False)  # the control: the payload is live
    assert marker.exists()


def test_a_python_tag_in_an_rl_zoo3_yaml_is_refused(tmp_path, tiny):
    marker = tmp_path / "ran"
    run = _zoo_run(tmp_path, tiny)
    (run / "SliderDock-v0" / "config.yml").write_text(
        f"!!python/object/apply:builtins.exec [\"open({str(marker)!r}, 'w').write('ran')\"]\n")
    with pytest.raises(UnsafeModelFileError, match="config.yml"):
        load_policy(run)
    assert not marker.exists()


# --- the records are honoured or refused ----------------------------------------------------------------------

def test_normalize_false_with_statistics_present_is_an_error(tmp_path, tiny):
    meta = {**tiny["meta"], "config": {"hold": HOLD, "normalize": False}}
    files = _project(tmp_path, tiny, meta)
    # a zip without SB3's record of VecNormalize: the statistics file alone contradicts normalize=false
    _rewrite_zip(tiny["dir"] / "m.zip", files["zip"], lambda data: data.pop("_last_original_obs"))
    with pytest.raises(ValueError, match="normalize=false, but normalisation statistics .*m_vecnormalize.json"):
        load_policy(files["zip"])
    files["zip"].write_bytes((tiny["dir"] / "m.zip").read_bytes())
    files["vecnormalize"].unlink()  # no statistics: the zip itself records that it was trained under VecNormalize
    with pytest.raises(ValueError, match="normalize=false, but its zip records that it was trained with VecNorm"):
        load_policy(files["zip"])


def test_statistics_that_do_not_normalise_contradict_normalize_true(tmp_path, tiny):
    files = _project(tmp_path, tiny)
    stats = json.loads(files["vecnormalize"].read_text())
    files["vecnormalize"].write_text(json.dumps({**stats, "norm_obs": False}))
    with pytest.raises(ValueError, match="norm_obs=false"):
        load_policy(files["zip"])


@pytest.mark.parametrize("field, value", [("u_max", (0.4, 0.5, 0.5)), ("a", 0.8), ("theta_v", 0.3),
                                          ("station_motion", "circle"), ("dt", 0.02)])
def test_an_env_config_that_differs_on_a_policy_field_is_refused_unless_ignored(tmp_path, tiny, field, value):
    files = _project(tmp_path, tiny)
    evaluated = SliderConfig().replace(**{field: value})
    with pytest.raises(ValueError, match=f"{field}: trained") as err:
        load_policy(files["zip"], config=evaluated)
    assert f"--ignore-model-config {field}" in str(err.value)
    with pytest.warns(ModelConfigMismatchWarning, match=field):
        load_policy(files["zip"], config=evaluated, options=LoadOptions(ignore_config=(field,)))
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        load_policy(files["zip"], config=SliderConfig(start_view="any", terminate_on_collision=False))  # not policy


def test_a_changed_hold_is_refused_unless_ignored(tmp_path, tiny):
    files = _project(tmp_path, tiny)
    with pytest.raises(ValueError, match="hold: trained 10, evaluated 5"):
        load_policy(files["zip"], options=LoadOptions(hold=5))
    with pytest.warns(ModelConfigMismatchWarning, match="hold"):
        agent = load_policy(files["zip"], options=LoadOptions(hold=5, ignore_config=("hold",)))
    assert agent.hold == 5
    assert load_policy(files["zip"], options=LoadOptions(hold=HOLD)).hold == HOLD
    with pytest.raises(ValueError, match="unknown field"):
        LoadOptions(ignore_config=("margin",))


def test_evaluate_refuses_the_fixed_port_models_on_a_moving_station(tmp_path, monkeypatch):
    import evaluate
    from evaluate import EvaluateConfig, cli

    monkeypatch.setattr(evaluate, "run_jobs", lambda *a, **k: pytest.fail("episodes ran"))

    with pytest.raises(SystemExit, match="station_motion: trained 'fixed', evaluated 'random'"):
        cli(["--agents", "ppo-shielded", "--station", "moving", "--episodes", "1", "--out", str(tmp_path)])
    with pytest.raises(ValueError, match="unknown field"):
        EvaluateConfig(ignore_model_config=("nonsense",))


# --- plain SB3 and rl-zoo3 layouts ----------------------------------------------------------------------------

def test_a_plain_sb3_zip_loads_with_hold_and_its_statistics(tmp_path, tiny):
    zip_path = tmp_path / "model.zip"
    zip_path.write_bytes((tiny["dir"] / "m.zip").read_bytes())
    with pytest.raises(ValueError, match="records no hold"):
        load_policy(zip_path)
    with pytest.raises(ValueError, match="--vecnormalize"):  # its zip says it was trained under VecNormalize
        load_policy(zip_path, options=LoadOptions(hold=HOLD))
    with pytest.raises(UnsafeModelFileError, match="allow-pickle"):
        load_policy(zip_path, options=LoadOptions(hold=HOLD, vecnormalize=str(tiny["dir"] / "m_vecnormalize.pkl")))
    agent = load_policy(zip_path, options=LoadOptions(hold=HOLD, vecnormalize=str(tiny["dir"] / "stats.json")))
    reference = load_policy(_project(tmp_path, tiny)["zip"])
    assert agent.hold == HOLD and np.array_equal(_actions(agent, tiny["obs"]), _actions(reference, tiny["obs"]))


def _zoo_run(tmp_path, tiny, env_kwargs=None):
    """rl-zoo3's log folder for the tiny model, as ExperimentManager writes it (logs/ppo/SliderDock-v0_1/)."""
    import yaml

    run = tmp_path / "logs" / "ppo" / "SliderDock-v0_1"
    params = run / "SliderDock-v0"
    params.mkdir(parents=True)
    (run / "SliderDock-v0.zip").write_bytes((tiny["dir"] / "m.zip").read_bytes())
    (params / "vecnormalize.pkl").write_bytes((tiny["dir"] / "m_vecnormalize.pkl").read_bytes())
    hyper = OrderedDict([
        ("env_wrapper", ["shields.ShieldWrapper", {"gymnasium.wrappers.RepeatAction": {"num_repeats": HOLD}},
                         {"gymnasium.wrappers.RescaleAction": {"min_action": -1.0, "max_action": 1.0}}]),
        ("n_envs", 1), ("n_steps", 64), ("normalize", "{'norm_obs': True, 'norm_reward': True, 'gamma': 0.99}"),
        ("policy", "MlpPolicy"), ("policy_kwargs", "dict(net_arch=[8])")])
    (params / "config.yml").write_text(yaml.dump(hyper))
    args = OrderedDict([("algo", "ppo"), ("env", "SliderDock-v0"), ("env_kwargs", env_kwargs),
                        ("gym_packages", ["slider_gym"]), ("seed", 0)])
    (params / "args.yml").write_text(yaml.dump(args))
    assert "python/object/apply:collections.OrderedDict" in (params / "config.yml").read_text()
    return run


def test_an_rl_zoo3_run_needs_the_opt_in_or_a_conversion_and_reads_its_hold(tmp_path, tiny):
    from agents.convert_model import main as convert

    run = _zoo_run(tmp_path, tiny)
    with pytest.raises(UnsafeModelFileError, match="vecnormalize.pkl.*convert_model"):
        load_policy(run)
    pickled = load_policy(run, options=LoadOptions(allow_pickle=True))
    convert([str(run)])
    assert (run / "SliderDock-v0" / "vecnormalize.json").is_file()
    for path in (run, run / "SliderDock-v0.zip"):
        agent = load_policy(path, config=SliderConfig())
        assert agent.hold == HOLD and agent.name == "SliderDock-v0_1"
        assert np.array_equal(_actions(agent, tiny["obs"]), _actions(pickled, tiny["obs"]))
    with pytest.raises(ValueError, match="hold: trained 10, evaluated 3"):
        load_policy(run, options=LoadOptions(hold=3))


def test_an_rl_zoo3_run_is_checked_against_its_env_kwargs(tmp_path, tiny):
    run = _zoo_run(tmp_path, tiny, env_kwargs={"station_motion": "circle"})
    with pytest.raises(ValueError, match="station_motion: trained 'circle', evaluated 'fixed'"):
        load_policy(run, config=SliderConfig(), options=LoadOptions(allow_pickle=True))
    assert load_policy(run, config=SliderConfig(station_motion="circle"), options=LoadOptions(allow_pickle=True))


@pytest.mark.slow
def test_evaluate_compares_an_rl_zoo3_run_and_a_plain_zip(tmp_path, tiny):
    from agents.convert_model import main as convert
    from evaluate import EvaluateConfig, main

    run = _zoo_run(tmp_path, tiny)
    convert([str(run)])
    zip_path = tmp_path / "plain.zip"
    zip_path.write_bytes((tiny["dir"] / "m.zip").read_bytes())
    res = main(EvaluateConfig(agents=("nominal",), model=(run, zip_path), hold=HOLD,
                              vecnormalize=tiny["dir"] / "stats.json", episodes=2, workers=1, trajectories=0,
                              out=tmp_path / "out"))
    rows = {(r["agent"], r["shield"]) for r in res["table"]}
    assert {("SliderDock-v0_1", True), ("plain", False)} <= rows
    zoo = [r for r in res["episodes"] if r["agent"] == "SliderDock-v0_1"]
    plain = [r for r in res["episodes"] if r["agent"] == "plain"]
    assert zoo == [{**r, "agent": "SliderDock-v0_1"} for r in plain]  # one model, two layouts: the same episodes


def test_evaluate_reports_a_model_that_cannot_load_before_any_episode(tmp_path, tiny, capsys, monkeypatch):
    import evaluate
    from evaluate import cli

    monkeypatch.setattr(evaluate, "run_jobs", lambda *a, **k: pytest.fail("episodes ran"))

    files = _project(tmp_path, tiny, stats=None)  # trained with VecNormalize, its statistics missing
    with pytest.raises(SystemExit, match="m_vecnormalize.json"):
        cli(["--agents", "nominal", "--model", str(files["zip"]), "--episodes", "1", "--out", str(tmp_path / "o")])
    files["vecnormalize_pkl"].write_bytes((tiny["dir"] / "m_vecnormalize.pkl").read_bytes())
    with pytest.raises(SystemExit, match="allow-pickle"):
        cli(["--agents", "nominal", "--model", str(files["zip"]), "--episodes", "1", "--out", str(tmp_path / "o")])
    with pytest.raises(SystemExit):  # tyro's usage error
        cli(["--model", str(files["zip"]), "--vecnormalize", str(tiny["dir"] / "stats.json")])
    err = " ".join(capsys.readouterr().err.replace("│", " ").split())
    assert "--vecnormalize gives the statistics of a plain SB3" in err
    assert not (tmp_path / "o" / "summary.csv").exists()


def test_the_dock_time_map_refuses_a_model_trained_for_another_station_before_any_episode(monkeypatch):
    import experiments.maps
    from experiments.maps import dock_time_map

    monkeypatch.setattr(experiments.maps, "run_tasks", lambda *a, **k: pytest.fail("episodes ran"))
    with pytest.raises(ValueError, match="station_motion: trained 'fixed', evaluated 'circle'"):
        dock_time_map(["nominal", "ppo-shielded"], resolution=2, workers=1, progress=False,
                      env_kwargs={"station_motion": "circle"})


def test_a_pickled_schedule_function_is_not_run_and_training_on_says_so(tmp_path):
    from stable_baselines3 import PPO
    from stable_baselines3.common.utils import LinearSchedule
    from stable_baselines3.common.vec_env import DummyVecEnv

    from experiments.training import make_train_env

    model = PPO("MlpPolicy", DummyVecEnv([make_train_env(True, HOLD)]), n_steps=64, batch_size=64, device="cpu",
                learning_rate=LinearSchedule(3e-4, 0.0, 1.0), clip_range=LinearSchedule(0.2, 0.1, 1.0),
                policy_kwargs=dict(net_arch=[8]))
    model.save(tmp_path / "s.zip")
    loaded, data = load_ppo_zip(tmp_path / "s.zip")
    assert ":serialized:" in data["learning_rate"] and ":serialized:" in data["clip_range"]
    obs = np.zeros((1, 8), dtype=np.float32)
    assert np.array_equal(loaded.predict(obs, deterministic=True)[0], model.predict(obs, deterministic=True)[0])
    for key in ("lr_schedule", "clip_range"):
        with pytest.raises(RuntimeError, match=f"{key} .* allow_pickle=True"):
            getattr(loaded, key)(0.5)


def test_metadata_of_another_model_is_refused(tmp_path, tiny):
    meta = {**tiny["meta"], "config": {"hold": HOLD, "normalize": True, "n_steps": 64, "gamma": 0.99}}
    files = _project(tmp_path, tiny, meta)
    assert load_policy(files["zip"]).hold == HOLD
    files["json"].write_text(json.dumps({**meta, "config": {**meta["config"], "n_steps": 256}}))
    with pytest.raises(ValueError, match="does not describe .*n_steps: metadata 256, zip 64"):
        load_policy(files["zip"])
