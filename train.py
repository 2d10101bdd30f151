"""Train Stable-Baselines3 PPO on SliderDock-v0 under the CBF shield (or, with --no-shield, without).

    python train.py                       # shielded, the shipped configuration
    python train.py --no-shield           # the unshielded baseline, same budget
    python train.py --station moving      # dock onto a moving station (seeded random smooth paths)
    python train.py --seeds 0 1 2 3 4     # one model per seed, in parallel (local pool; --engine ray for Ray)
    python train.py --preset lagrangian   # a safe-RL method's preset (train.METHODS): penalty,
                                          # lagrangian, shielded, teacher, unshielded
    python train.py --presets penalty lagrangian shielded teacher unshielded --seeds 0 1 2 3 4
                                          # the safe-RL study: every method over five seeds
    python train.py --help                # every option, with its help text

The stack, innermost first, is SliderDock-v0 -> ShieldWrapper -> RepeatAction(hold)
-> RescaleAction(-1, 1) under SB3's VecNormalize: the policy acts in [-1, 1]^3 every
``hold`` control periods, and the shield, inside, re-projects the held action at 100 Hz.
By default it runs on the native vector environment (``gym.make_vec``: every env, the
shield and the hold in one compiled call; ``experiments.training.make_native_train_env``);
``--vec-env dummy`` / ``subproc`` build the same stack per env under SB3's DummyVecEnv /
SubprocVecEnv. Progress is shown with a
progress bar; TensorBoard logs, checkpoints, the evaluation curve and the final
model with its observation statistics go to ``out``.
"""

from __future__ import annotations

import json
import math
import os
import sys
import time
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Annotated, Any, Literal

import tyro

from experiments.outputs import check_out

ROOT = Path(__file__).resolve().parent


METHOD_FIELDS = ("shield", "algo", "cmdp", "cost_penalty", "correction_penalty", "cost_limit")
"""The :class:`TrainConfig` fields that make a safe-RL method; :data:`METHODS` sets them."""
METHODS: dict[str, dict[str, Any]] = {
    "penalty": {"shield": False, "cmdp": True, "cost_penalty": 0.1},
    "lagrangian": {"shield": False, "cmdp": True, "algo": "ppo-lagrangian", "cost_limit": 5.0},
    "shielded": {},
    "teacher": {"correction_penalty": 0.3},
    "unshielded": {"shield": False},
}
"""The safe-RL methods compared on the RL page (``--preset NAME``, or ``--presets`` for a study), by the
settings of :data:`METHOD_FIELDS` they change from the defaults:

- ``penalty``: PPO without the shield on the CMDP preset, each control period in violation charged in the reward;
- ``lagrangian``: PPO-Lagrangian without the shield on the CMDP preset, a budget of 5 periods in violation per episode;
- ``shielded``: PPO trained and run under the shield (the shipped ``ppo_shielded``);
- ``teacher``: PPO under the shield with its correction charged in the reward, meant to run without it too;
- ``unshielded``: PPO without the shield, a collision ending the episode at a cost of 100 (the shipped
  ``ppo_unshielded``)."""


@dataclass(frozen=True)
class TrainConfig:
    """PPO on SliderDock-v0. The defaults are the configuration of the shipped models."""

    shield: bool = True
    """Train under the CBF shield (--no-shield for the unshielded baseline)."""
    algo: Literal["ppo", "ppo-lagrangian"] = "ppo"
    """SB3's PPO, or PPO-Lagrangian on info["cost"] (experiments.lagrangian.PPOLagrangian: a cost critic and a
    Lagrange multiplier, OmniSafe's PPOLag formulation)."""
    cmdp: bool = False
    """Train on the constrained-RL preset (slider_gym.CMDP_KWARGS, as SliderDockCMDP-v0): a keep-out violation
    neither ends the episode nor costs reward; it is charged in info["cost"] only."""
    cost_penalty: float = 0.0
    """Reward charged per control period in violation (info["cost"]): the penalty method of constrained RL."""
    correction_penalty: float = 0.0
    """Reward charged per unit of the shield's correction |u - u_policy| [m/s, rad/s] of each step's last period:
    the shield as a teacher (needs the shield)."""
    correction_penalty_final: Annotated[float | None, tyro.conf.arg(help_behavior_hint="(default: none, constant)")] = None
    """Ramp the correction charge linearly from --correction-penalty at the start to this at the end of training
    (experiments.training.PenaltyRamp)."""
    cost_limit: float = 5.0
    """PPO-Lagrangian's cost budget per episode [control periods in violation]."""
    lagrangian_init: float = 0.001
    """PPO-Lagrangian's initial multiplier (OmniSafe's default)."""
    lagrangian_lr: float = 0.035
    """PPO-Lagrangian's Adam step size on the multiplier (OmniSafe's default)."""
    cost_advantage: Literal["standardize", "centre"] = "standardize"
    """PPO-Lagrangian's cost advantage: standardised over the rollout like the reward's, or only centred
    (OmniSafe 0.5.0's PPOLag), experiments.lagrangian.combine."""
    preset: Annotated[Literal["penalty", "lagrangian", "shielded", "teacher", "unshielded"] | None,
                      tyro.conf.arg(help_behavior_hint="(default: none)")] = None
    """Start from a safe-RL method's settings (train.METHODS); flags given beside it override them, within the
    method (e.g. --preset penalty --cost-penalty 0.3)."""
    presets: Annotated[tuple[Literal["penalty", "lagrangian", "shielded", "teacher", "unshielded"], ...],
                       tyro.conf.arg(help_behavior_hint="(default: none)")] = ()
    """The safe-RL study: train each of these methods (train.METHODS) over --seeds, method m's seed s into
    <out>/<m>/seed_<s>/ (an evaluate.py --seed-models folder), and draw their learning curves into
    <out>/learning_curves.png."""
    total_timesteps: int = 600_000
    """Policy steps to train for (each is `hold` control periods)."""
    seed: int = 0
    """Seed of PPO and of the training environments (env i uses seed + i)."""
    hold: int = 10
    """Control periods (10 ms each) per policy action: the policy acts at 100/hold Hz."""
    n_envs: int = 8
    """Parallel training environments."""
    vec_env: Literal["native", "dummy", "subproc"] = "native"
    """The native vector environment (all envs, the shield and the hold in one compiled call, through
    experiments.sb3_vec_env.SB3VecEnv), or SB3's DummyVecEnv (one process) or SubprocVecEnv (one process per
    env) of single-env stacks."""
    normalize: bool = True
    """Normalise observations and rewards with VecNormalize."""
    learning_rate: float = 3e-4
    """Adam step size."""
    n_steps: int = 256
    """Rollout length per environment between updates."""
    batch_size: int = 256
    """Minibatch size."""
    n_epochs: int = 10
    """Passes over each rollout."""
    gamma: float = 0.995
    """Discount per policy step."""
    gae_lambda: float = 0.95
    """GAE lambda."""
    ent_coef: float = 0.0
    """Entropy bonus."""
    clip_range: float = 0.2
    """PPO clip range."""
    net_arch: tuple[int, ...] = (64, 64)
    """Hidden layers of the policy and value networks."""
    log_std_init: float = -0.5
    """Initial log standard deviation of the Gaussian policy."""
    start_view: Literal["in_view", "out_of_view", "any"] = "in_view"
    """Start distribution of the training episodes."""
    station: Literal["fixed", "moving", "constant", "circle", "random"] = "fixed"
    """The docking station: fixed (the paper) or moving (``moving`` is the seeded random smooth path)."""
    eval_freq: int = 50_000
    """Evaluate (deterministic, at the control rate) every this many policy steps."""
    eval_episodes: int = 20
    """Episodes per evaluation; seeds 900_000 + i, away from training and evaluate.py's seeds."""
    checkpoint_freq: int = 100_000
    """Save a checkpoint every this many policy steps."""
    out: Path = Path("runs/ppo")
    """Folder for TensorBoard logs, checkpoints, curve, config and the final model."""
    export: Annotated[Path | None, tyro.conf.arg(help_behavior_hint="(default: no export)")] = None
    """Also export the final model as <export>.zip, <export>_vecnormalize.json and <export>.json
    (e.g. agents/models/ppo_shielded)."""
    progress_bar: bool = True
    """Show a progress bar."""
    verbose: int = 1
    """SB3 verbosity (0 quiet, 1 info)."""
    seeds: Annotated[tuple[int, ...], tyro.conf.arg(help_behavior_hint="(default: none, one model at --seed)")] = ()
    """Train one model per seed instead of one at --seed: seed s into <out>/seed_<s>/, its model exported there
    as ppo_shielded or ppo_unshielded (a --models-dir / --seed-models folder for evaluate.py), the seeds in
    parallel on --engine, one core each, with a progress bar over the seeds."""
    engine: Literal["local", "ray"] = "local"
    """Where --seeds run: the local process pool, or Ray tasks (the [ray] extra)."""
    address: Annotated[str | None, tyro.conf.arg(help_behavior_hint="(default: a local ray.init())")] = None
    """A running Ray cluster for --engine ray (e.g. auto)."""
    workers: Annotated[int, tyro.conf.arg(help_behavior_hint=lambda n: f"(default: the number of CPUs, {n} here)")] = (
        field(default_factory=lambda: os.cpu_count() or 1))
    """Parallel trainings with --seeds (the local pool's processes, or a local Ray's CPUs)."""
    resume: bool = False
    """Continue a --seeds run in --out from its chunk log (seeds.chunks.jsonl: each seed recorded as its training
    finishes), training only the seeds it lacks; refused if the log's settings differ."""
    retries: int = 2
    """Times a --seeds training whose worker process died is run again before the run stops."""

    def __post_init__(self) -> None:
        for name in ("total_timesteps", "hold", "n_envs", "n_steps", "batch_size", "n_epochs", "eval_freq",
                     "eval_episodes", "checkpoint_freq"):
            if getattr(self, name) <= 0:
                raise ValueError(f"{name} must be > 0, got {getattr(self, name)}")
        if not 0 < self.gamma <= 1 or not 0 < self.gae_lambda <= 1:
            raise ValueError(f"gamma and gae_lambda must be in (0, 1], got {self.gamma}, {self.gae_lambda}")
        if self.learning_rate <= 0 or self.clip_range <= 0 or self.ent_coef < 0:
            raise ValueError("learning_rate and clip_range must be > 0 and ent_coef >= 0")
        if not 0 <= self.seed < 2**32:
            raise ValueError(f"seed must be in [0, 2**32), got {self.seed}")
        check_out("--out", self.out, "folder")
        if len(set(self.seeds)) != len(self.seeds) or any(s < 0 for s in self.seeds):
            raise ValueError(f"seeds must be distinct and >= 0, got {self.seeds}")
        if self.address is not None and self.engine != "ray":
            raise ValueError(f"address {self.address!r} needs engine 'ray'")
        if self.workers <= 0:
            raise ValueError(f"workers must be > 0, got {self.workers}")
        if self.seeds and self.export is not None:
            raise ValueError("--export exports one model; with --seeds each seed's model is exported in its folder")
        if not self.net_arch or min(self.net_arch) <= 0:
            raise ValueError(f"net_arch must be positive layer sizes, got {self.net_arch}")
        if self.resume and not self.seeds:
            raise ValueError("--resume continues a --seeds run (each finished seed is a chunk); a single training "
                             "has none (its checkpoints are in <out>/checkpoints)")
        if self.retries < 0:
            raise ValueError(f"retries must be >= 0, got {self.retries}")
        for name in ("cost_penalty", "correction_penalty", "cost_limit", "lagrangian_init", "lagrangian_lr"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value >= 0):
                raise ValueError(f"{name} must be finite and >= 0, got {value!r}")
        if self.correction_penalty_final is not None and not (
                self.correction_penalty > 0 and math.isfinite(self.correction_penalty_final)
                and self.correction_penalty_final > 0):
            raise ValueError(f"correction_penalty_final {self.correction_penalty_final!r} ramps the correction charge: "
                             f"it needs --correction-penalty > 0 and a finite value > 0")
        if self.correction_penalty > 0 and not self.shield:
            raise ValueError(f"correction_penalty {self.correction_penalty} charges the shield's correction: it "
                             f"needs the shield (drop --no-shield)")
        if self.algo != "ppo-lagrangian":
            changed = [f"{n}={getattr(self, n)}" for n in ("cost_limit", "lagrangian_init", "lagrangian_lr",
                                                            "cost_advantage")
                       if getattr(self, n) != getattr(TrainConfig, n)]
            if changed:
                raise ValueError(f"{', '.join(changed)} set PPO-Lagrangian's settings: they need --algo "
                                 f"ppo-lagrangian, got --algo {self.algo}")
        elif self.lagrangian_lr == 0:
            raise ValueError("lagrangian_lr must be > 0")
        if self.preset is not None and self.method != self.preset:
            raise ValueError(f"--preset {self.preset} with these flags is a {self.method!r} run ({self._method_text()}); "
                             f"drop the flag that changes the method")
        if self.presets:
            if not self.seeds:
                raise ValueError("--presets trains each method over --seeds: give them (e.g. --seeds 0 1 2 3 4)")
            if len(set(self.presets)) != len(self.presets):
                raise ValueError(f"presets must be distinct, got {self.presets}")
            changed = [f for f in METHOD_FIELDS if getattr(self, f) != getattr(TrainConfig, f)]
            if changed or self.preset is not None:
                raise ValueError(f"with --presets each method's settings come from train.METHODS; got "
                                 f"{', '.join(changed) or '--preset'} as well")

    def _method_text(self) -> str:
        return ", ".join(f"{f}={getattr(self, f)!r}" for f in METHOD_FIELDS)

    @property
    def method(self) -> str:
        """The method's name: ``lagrangian``, ``teacher`` (a correction penalty), ``penalty`` (a cost penalty),
        ``shielded`` or ``unshielded``; the exported model is ``ppo_<method>``."""
        if self.algo == "ppo-lagrangian":
            return "lagrangian"
        if self.correction_penalty > 0:
            return "teacher"
        if self.cost_penalty > 0:
            return "penalty"
        return "shielded" if self.shield else "unshielded"


def main(cfg: TrainConfig) -> dict:
    """Train; return a summary (paths, wall time, last evaluation)."""
    import torch
    from stable_baselines3 import PPO
    from stable_baselines3.common.callbacks import CallbackList
    from stable_baselines3.common.env_util import make_vec_env
    from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv, VecNormalize

    from experiments.lagrangian import PPOLagrangian
    from experiments.training import (TRAIN_INFO_KEYS, InfoPenalty, PenaltyRamp, SafetyEvalCallback,
                                      StatsCheckpointCallback, code_revision, export_model, learning_curve_figure,
                                      make_native_train_env, make_train_env)
    from slider_gym import CMDP_KWARGS, station
    from slider_gym.config import SliderConfig

    torch.set_num_threads(1)
    out = Path(cfg.out)
    out.mkdir(parents=True, exist_ok=True)
    # The paper's defaults but for the start distribution; terminate_on_collision stays on for training unless
    # --cmdp. This one config builds the training and evaluation environments and is recorded in the metadata.
    env_overrides = {"start_view": cfg.start_view, "station_motion": station.CHOICES[cfg.station],
                     **(CMDP_KWARGS if cfg.cmdp else {})}
    env_config = SliderConfig(**env_overrides)
    penalties = {k: w for k, w in (("cost", cfg.cost_penalty), ("shield_correction", cfg.correction_penalty)) if w > 0}
    read = set(penalties) | ({"cost"} if cfg.algo == "ppo-lagrangian" else set())  # what the learner reads
    info_keys = TRAIN_INFO_KEYS + tuple(sorted(read))
    if cfg.vec_env == "native":
        venv = make_native_train_env(cfg.shield, cfg.hold, cfg.n_envs, info_keys=info_keys, **env_overrides)
        venv.seed(cfg.seed)  # env i uses seed + i, as make_vec_env seeds them
    else:
        vec_cls = SubprocVecEnv if cfg.vec_env == "subproc" else DummyVecEnv
        venv = make_vec_env(make_train_env(cfg.shield, cfg.hold, **env_overrides), n_envs=cfg.n_envs,
                            seed=cfg.seed, vec_env_cls=vec_cls)
    penalty = None
    if penalties:
        venv = penalty = InfoPenalty(venv, penalties)
    vec_norm = None
    if cfg.normalize:
        venv = vec_norm = VecNormalize(venv, norm_obs=True, norm_reward=True, gamma=cfg.gamma)

    algo_cls, algo_kwargs = PPO, {}
    if cfg.algo == "ppo-lagrangian":
        algo_cls = PPOLagrangian
        algo_kwargs = {"cost_limit": cfg.cost_limit, "lagrangian_init": cfg.lagrangian_init,
                       "lagrangian_lr": cfg.lagrangian_lr, "cost_advantage": cfg.cost_advantage}
    model = algo_cls("MlpPolicy", venv, learning_rate=cfg.learning_rate, n_steps=cfg.n_steps,
                     batch_size=cfg.batch_size, n_epochs=cfg.n_epochs, gamma=cfg.gamma, gae_lambda=cfg.gae_lambda,
                     ent_coef=cfg.ent_coef, clip_range=cfg.clip_range, seed=cfg.seed, device="cpu",
                     verbose=cfg.verbose, tensorboard_log=str(out / "tb"),
                     policy_kwargs={"net_arch": list(cfg.net_arch), "log_std_init": cfg.log_std_init}, **algo_kwargs)
    meta = {"method": cfg.method,
            "config": {k: (str(v) if isinstance(v, Path) else v) for k, v in asdict(cfg).items()},
            "env_config": env_config.to_dict(), "command": " ".join([Path(sys.argv[0]).name, *sys.argv[1:]]),
            "revision": code_revision(ROOT)}
    (out / "config.json").write_text(json.dumps(meta, indent=1))

    evaluator = SafetyEvalCallback(cfg.eval_freq, [900_000 + i for i in range(cfg.eval_episodes)], cfg.shield,
                                   cfg.hold, out, env_overrides, verbose=cfg.verbose)
    checkpoints = StatsCheckpointCallback(max(cfg.checkpoint_freq // cfg.n_envs, 1), str(out / "checkpoints"),
                                          name_prefix="ppo", save_vecnormalize=cfg.normalize)
    callbacks = [checkpoints, evaluator]
    if cfg.correction_penalty_final is not None:
        callbacks.insert(0, PenaltyRamp(penalty, "shield_correction", cfg.correction_penalty,
                                        cfg.correction_penalty_final, cfg.total_timesteps))
    t0 = time.perf_counter()
    model.learn(cfg.total_timesteps, callback=CallbackList(callbacks),
                progress_bar=cfg.progress_bar, tb_log_name=cfg.method)
    wall = time.perf_counter() - t0
    meta["wall_s"] = wall
    meta["curve"] = evaluator.history
    if cfg.algo == "ppo-lagrangian":
        meta["lagrangian"] = [{"timesteps": t, "lambda": lam, "episode_cost": None if jc != jc else jc}
                              for t, lam, jc in model.history]
    final = export_model(model, vec_norm, out / "final_model", meta)
    exported = None
    if cfg.export is not None:
        exported = [str(p) for p in export_model(model, vec_norm, Path(cfg.export), meta).values()]
    learning_curve_figure(evaluator.history, out / "learning_curve.png",
                          f"PPO {cfg.method}, seed {cfg.seed}: {wall / 60:.1f} min wall")
    venv.close()
    last = evaluator.history[-1] if evaluator.history else {}
    print(f"trained {cfg.total_timesteps} policy steps in {wall / 60:.1f} min; last eval: {last}")
    print(f"wrote {out}/ ({', '.join(p.name for p in final.values())}, learning_curve.png, curve.json, tb/, "
          f"checkpoints/)" + (f" and exported {exported}" if exported else ""))
    return {"out": str(out), "wall_s": wall, "last_eval": last, "model": str(final["zip"]),
            "meta": str(final["json"]), "exported": exported}


def seed_config(cfg: TrainConfig, seed: int) -> TrainConfig:
    """The config of seed ``seed`` of a ``--seeds`` run: its own folder, its model exported there, quiet."""
    out = Path(cfg.out) / f"seed_{seed}"
    return replace(cfg, seed=seed, seeds=(), out=out, export=out / f"ppo_{cfg.method}", progress_bar=False, verbose=0,
                   resume=False)


def method_config(cfg: TrainConfig, method: str) -> TrainConfig:
    """``cfg`` with method ``method``'s settings (:data:`METHODS`), into ``<out>/<method>``."""
    return replace(cfg, **{**{f: getattr(TrainConfig, f) for f in METHOD_FIELDS}, **METHODS[method]}, preset=method,
                   presets=(), out=Path(cfg.out) / method)


def train_seeds(cfg: TrainConfig) -> list[dict]:
    """Train every seed of ``cfg.seeds`` (:func:`seed_config`), for each method of ``cfg.presets`` if any, on
    ``cfg.engine``; their summaries, in order (method by method)."""
    from experiments.checkpoint import ChunkLog, guard, resume_command, tyro_args
    from experiments.engine import Engine, run_tasks

    engine = Engine(cfg.engine, cfg.workers, cfg.address, retries=cfg.retries)
    runs = [method_config(cfg, m) for m in cfg.presets] or [cfg]
    tasks = [seed_config(r, s) for r in runs for s in cfg.seeds]
    Path(cfg.out).mkdir(parents=True, exist_ok=True)
    # the log's settings: what defines the trainings, not where they run nor how they report
    settings = {k: v for k, v in asdict(cfg).items()
                if k not in ("out", "resume", "retries", "engine", "address", "workers", "progress_bar", "verbose")}
    log = ChunkLog.open(Path(cfg.out) / "seeds.chunks.jsonl", "train_seeds", settings, tasks, cfg.resume)
    missing = [f for r in log.done.values() for f in r["exported"] if not Path(f).is_file()]
    if missing:
        raise ValueError(f"--resume: the chunk log {str(log.path)!r} records seeds whose model files are gone: "
                         f"{missing} (run without --resume to train every seed anew)")
    if cfg.resume:
        print(f"resuming: {log.resumed} of {len(tasks)} seeds read from {log.path}")
    with guard(log, resume_command("train.py", tyro_args(cfg)), "train.py"):
        results = run_tasks(main, tasks, engine, f"PPO, {len(runs)} method(s) x {len(cfg.seeds)} seeds", unit="run",
                            done=log.done, on_result=log.record,
                            label=lambda c: f"{c.method} seed {c.seed} into {c.out}")
    for t, r in zip(tasks, results):
        print(f"{t.method} seed {t.seed}: {r['wall_s'] / 60:.1f} min, last eval {r['last_eval']}, "
              f"model {r['exported'][0]}")
    if cfg.presets:
        from experiments.training import methods_curve_figure

        curves: dict[str, list[list[dict]]] = {}
        for t, r in zip(tasks, results):
            curves.setdefault(t.method, []).append(json.loads(Path(r["meta"]).read_text())["curve"])
        path = methods_curve_figure(curves, Path(cfg.out) / "learning_curves.png",
                                    f"{len(cfg.seeds)} seeds, {cfg.total_timesteps} policy steps each")
        print(f"wrote {path}; the table: python evaluate.py --seed-models {cfg.out}/*/seed_*")
    return results


def _preset_default(args: list[str]) -> TrainConfig:
    """The defaults the command line starts from: ``--preset NAME``'s method (:data:`METHODS`), or the
    shipped configuration."""
    names = [a.split("=", 1)[1] for a in args if a.startswith("--preset=")]
    names += [args[i + 1] for i, a in enumerate(args[:-1]) if a == "--preset"]
    if len(names) == 1 and names[0] in METHODS:
        return TrainConfig(**METHODS[names[0]], preset=names[0])
    return TrainConfig()  # no preset, or one tyro refuses by name


def parse(argv: list[str] | None = None, prog: str = "train.py") -> TrainConfig:
    """``argv`` (default: the command line) as a :class:`TrainConfig`, from ``--preset``'s defaults if given."""
    args = sys.argv[1:] if argv is None else list(argv)
    return tyro.cli(TrainConfig, args=args, prog=prog, default=_preset_default(args))


def cli(argv: list[str] | None = None) -> dict | list[dict]:
    """Parse ``argv`` (default: the command line) into a :class:`TrainConfig` and train."""
    prog = Path(sys.argv[0]).name if argv is None else "train.py"
    try:
        cfg = parse(argv, prog)
        return train_seeds(cfg) if cfg.seeds else main(cfg)
    except ValueError as exc:
        raise SystemExit(f"{prog}: error: {exc}") from None


def entry_point() -> None:
    """The ``slider-dock-train`` command of an installed package: :func:`cli` on the command line."""
    cli()


if __name__ == "__main__":
    cli()
