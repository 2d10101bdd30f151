"""Bitwise fingerprints of the shield's projections and of the shielded vector env, to compare two revisions.

A change meant to keep the arithmetic (a refactor, a faster loop, another parallel split) must leave
every projection and trajectory the same bit for bit, and then the falsification and Monte-Carlo results
still hold for it. This script writes SHA-256 fingerprints (JSON) of:

- ``qp.project_batch`` on ``--states`` seeded states per config (nine configs: the default, the paper's
  plain QP, declared uncertainty, cubic alpha, fast gains, anisotropic gains, a moving station with
  uncertainty, a random station, margin 2), a mix of starts near the port, in and out of view, fast,
  with actions up to 1e300, random certificate memories and the finite-time lock mode; the parallel batch
  must equal the serial one (checked here), and 300 ``Shield.project`` calls per config;
- 400 steps of a ``ShieldedVectorEnv`` of 48 environments per config (seven of them), its observations,
  rewards, flags, shield infos, memories, states and estimates;
- the same steps of the unshielded ``SliderDockVectorEnv`` (serial and parallel, which must agree, with
  ``hold=3`` for the parallel one too), and 600 steps of the single environment
  (``gym.make("SliderDock-v0")``) with a noisy estimate and a moving station, through their public APIs;
- with ``--exact-plant``, 2,000 exact plant periods per plant (``slider_gym.dynamics.propagate_exact6``).

The configs integrate by RK4 (``integrator="rk4"``, where the config has the field), the arithmetic of the
revisions before the exact integrator.

Run it at each revision (a worktree for the old one, with its own ``NUMBA_CACHE_DIR``) and compare::

    PYTHONPATH=. python benchmarks/fingerprint.py /tmp/new.json
    (cd /tmp/old && PYTHONPATH=. NUMBA_CACHE_DIR=/tmp/nbc_old python benchmarks/fingerprint.py /tmp/old.json)

``PYTHONPATH=.`` on both sides: a script's directory is ``benchmarks/``, so without it ``shields`` and
``slider_gym`` come from wherever the project is installed, not from the checkout being fingerprinted.
    cmp /tmp/new.json /tmp/old.json && echo "the same, bit for bit"
"""
from __future__ import annotations

import argparse
import dataclasses
import hashlib
import json
import zlib
from pathlib import Path

import gymnasium as gym
import numpy as np

import slider_gym  # noqa: F401  (registers SliderDock-v0)
from shields import Shield, margins, qp
from shields.vector import ShieldedVectorEnv
from slider_gym.config import SliderConfig, Uncertainty

# RK4 for every config where the config has the choice (the old side's configs have no integrator field and
# integrate by RK4), so that the comparison across revisions is of the same arithmetic
RK4 = {"integrator": "rk4"} if "integrator" in {f.name for f in dataclasses.fields(SliderConfig)} else {}
ALL = Uncertainty(gain_ratio=(0.94, 1.06), mass_ratio=(0.96, 1.04), inertia_ratio=(0.96, 1.04), force=0.08,
                  torque=0.004, position_error=4e-4, heading_error=4e-4, velocity_error=8e-4, yaw_rate_error=8e-4)
CONFIGS = {
    "default": SliderConfig(**RK4),
    "margin0": SliderConfig(margin=0.0, **RK4),
    "uncertain": SliderConfig(uncertainty=ALL, **RK4),
    "cubic": SliderConfig(alpha="cubic", **RK4),
    "cubic_k20_c40": SliderConfig(alpha="cubic", k=20.0, c=40.0, u_max=0.5, **RK4),
    # translational gains 10% apart: the certification's velocity set rejects a wider spread
    "aniso": SliderConfig(c=(40.0, 36.0, 40.0), k=5.0, **RK4),
    # at 0.01 m/s: the certification rejects this uncertainty on a station moving at 0.015 m/s
    "circle_unc": SliderConfig(uncertainty=ALL, station_motion="circle", station_speed=0.01, **RK4),
    "random_port": SliderConfig(station_motion="random", station_speed=0.2, **RK4),
    "margin2": SliderConfig(margin=2.0, **RK4),
}

def digest(a) -> str:
    """The first 16 hex digits of the SHA-256 of an array's bytes."""
    return hashlib.sha256(np.ascontiguousarray(a).tobytes()).hexdigest()[:16]

def corpus(cfg, n, seed):
    """``n`` seeded projection inputs for ``cfg``: states, ports, actions, half-angles, memories."""
    rng = np.random.default_rng(seed)
    x = np.zeros((n, 6))
    kind = rng.integers(0, 5, n)
    r = np.where(kind == 0, rng.uniform(0, 0.15, n), np.where(kind == 1, rng.uniform(0.15, 0.8, n), rng.uniform(0.2, 3.5, n)))
    ang = rng.uniform(-np.pi, np.pi, n)
    x[:, 0], x[:, 1] = r * np.cos(ang), r * np.sin(ang)
    psi = np.arctan2(-x[:, 1], -x[:, 0])
    x[:, 2] = np.where(kind == 3, rng.uniform(-np.pi, np.pi, n), psi + rng.uniform(-1.2, 1.2, n) * cfg.theta_v)
    x[:, 3:5] = rng.uniform(-0.3, 0.3, (n, 2)) * np.where(kind[:, None] == 4, 3.0, 1.0)
    x[:, 5] = rng.uniform(-0.5, 0.5, n)
    up = rng.uniform(-0.6, 0.6, (n, 3))
    big = rng.integers(0, 8, n)
    up *= np.where(big == 0, 1e3, np.where(big == 1, 1e16, np.where(big == 2, 1e300, 1.0)))[:, None]
    mem = rng.integers(0, qp.MEM_ALL + 1, n)
    mem[rng.uniform(size=n) < 0.5] = 0
    tv = np.where(rng.uniform(size=n) < 0.6, qp.AUTO_LOCK, cfg.theta_v)
    ports = np.zeros((n, 4))
    vmax = Shield(cfg).params[margins.P_PORT_V]
    if vmax > 0:
        ports[:, :2] = rng.uniform(-0.5, 0.5, (n, 2))
        x[:, :2] += ports[:, :2]
        s = rng.uniform(0, vmax, n); a = rng.uniform(-np.pi, np.pi, n)
        ports[:, 2], ports[:, 3] = s * np.cos(a), s * np.sin(a)
    return x, ports, up, tv, mem

def batch(run, x, ports, up, tv, sp, mem):
    """One batch projection's outputs by name (u, act, s, h, b, st, md), from either layout of the batch driver:
    one result record per state (``qp.result_fields``) or the separate output arrays of earlier revisions."""
    n = x.shape[0]
    st, md, act = np.empty(n, np.int64), np.empty(n, np.int64), np.zeros((n, 3), bool)
    if hasattr(qp, "result_fields"):
        res = np.empty((n, qp.N_RES))
        run(x, ports, up, tv, sp, mem, res, act, st, md)
        f = qp.result_fields(res)
        return dict(u=f.u.copy(), act=act, s=f.slack.copy(), h=f.h.copy(), b=f.b_block.copy(), st=st, md=md)
    o = dict(u=np.empty((n, 3)), act=act, s=np.empty((n, 3)), h=np.empty((n, 3)), b=np.empty((n, qp.N_OUTB)),
             st=st, md=md)
    run(x, ports, up, tv, sp, mem, o["u"], o["act"], o["s"], o["h"], o["b"], o["st"], o["md"])
    return o


def shield_prints(n):
    """Fingerprints of the batch (serial = parallel, checked) and of single calls, per config."""
    out = {}
    for name, cfg in CONFIGS.items():
        sh = Shield(cfg)
        x, ports, up, tv, mem = corpus(cfg, n, zlib.crc32(name.encode()) % 1000)
        o, o2 = batch(qp.project_batch, x, ports, up, tv, sh.params, mem), \
            batch(qp.project_batch_parallel, x, ports, up, tv, sh.params, mem)
        for k in o:
            assert digest(o[k]) == digest(o2[k]), (name, k)
        out[f"shield/{name}"] = {k: digest(v) for k, v in o.items()}
        out[f"shield/{name}/status_counts"] = np.bincount(o["st"], minlength=3).tolist()
        # single calls through Shield.project on a subset
        results = [sh.project(x[i], up[i], theta_v="auto" if tv[i] < 0 else None, memory=int(mem[i]),
                              port=ports[i] if cfg.station_motion != "fixed" else None) for i in range(300)]
        res = np.array([[*r.u, *r.u_policy, *r.slack, *r.h, *r.b, *r.active, r.theta_v, r.lock_certified, r.memory,
                         qp.STATUS_NAMES.index(r.status), qp.MODE_NAMES.index(r.mode)] for r in results], dtype=float)
        out[f"project/{name}"] = digest(res)
    return out

def vec_prints(steps):
    """Fingerprints of ``steps`` steps of a shielded vector env of 48 environments, per config."""
    out = {}
    for name, cfg in CONFIGS.items():
        if name in ("margin2", "cubic_k20_c40"):
            continue
        env = ShieldedVectorEnv(gym.make_vec("SliderDock-v0", num_envs=48, config=cfg))
        obs, info = env.reset(seed=7)
        rng = np.random.default_rng(3)
        lo, hi = env.single_action_space.low, env.single_action_space.high
        hs = hashlib.sha256()
        for t in range(steps):
            a = rng.uniform(lo, hi, (48, 3)) * (1e6 if t % 37 == 5 else 1.0)
            obs, rew, term, trunc, info = env.step(a.astype(np.float32))
            for arr in (obs, rew, term, trunc, info["shield_u"], info["shield_h"], info["shield_b"], env.memory,
                        env.env.states, env.env.estimates):
                hs.update(np.ascontiguousarray(arr).tobytes())
        out[f"vec/{name}"] = hs.hexdigest()[:16]
        out[f"vec/{name}/counts"] = env.status_counts.sum(axis=0).tolist()
    return out

def plain_vec_prints(steps):
    """Fingerprints of ``steps`` steps of the unshielded vector env of 48 environments, per config: serial,
    parallel (checked equal) and ``hold=3``."""
    out = {}
    for name, cfg in CONFIGS.items():
        if name in ("margin2", "cubic_k20_c40", "margin0"):
            continue
        for label, kw in (("serial", dict(parallel=False)), ("parallel", dict(parallel=True)),
                          ("hold3", dict(parallel=True, hold=3))):
            env = gym.make_vec("SliderDock-v0", num_envs=48, config=cfg, **kw)
            obs, info = env.reset(seed=11)
            rng = np.random.default_rng(5)
            lo, hi = env.single_action_space.low, env.single_action_space.high
            hs = hashlib.sha256()
            for t in range(steps):
                a = rng.uniform(lo, hi, (48, 3)) * (1e6 if t % 37 == 5 else 1.0)
                obs, rew, term, trunc, info = env.step(a.astype(np.float32))
                for arr in (obs, rew, term, trunc, info["h"], info["cost"], info["applied_action"], info["port"],
                            env.states, env.estimates):
                    hs.update(np.ascontiguousarray(arr).tobytes())
            out[f"plainvec/{name}/{label}"] = hs.hexdigest()[:16]
        assert out[f"plainvec/{name}/serial"] == out[f"plainvec/{name}/parallel"], name
    return out

def single_prints(steps):
    """Fingerprints of ``steps`` steps of ``gym.make("SliderDock-v0")`` (its default wrappers), with a noisy
    estimate and a moving station, and with the defaults."""
    out = {}
    for name in ("default", "circle_unc", "random_port"):
        env = gym.make("SliderDock-v0", config=CONFIGS[name])
        obs, info = env.reset(seed=13)
        rng = np.random.default_rng(9)
        lo, hi = env.action_space.low, env.action_space.high
        hs = hashlib.sha256()
        for t in range(steps):
            a = rng.uniform(lo, hi) * (1e6 if t % 37 == 5 else 1.0)
            obs, rew, term, trunc, info = env.step(a.astype(np.float32))
            hs.update(np.ascontiguousarray(obs).tobytes())
            hs.update(np.array([rew, term, trunc, info["cost"], info["time"]], dtype=np.float64).tobytes())
            for key in ("state", "estimate", "port", "h", "applied_action"):
                hs.update(np.ascontiguousarray(info[key]).tobytes())
            if term or trunc:
                obs, info = env.reset()
        out[f"single/{name}"] = hs.hexdigest()[:16]
    return out

def plant_prints(n):
    """Fingerprints of ``n`` exact periods (``slider_gym.dynamics.propagate_exact6``) per plant: the
    defaults, anisotropic gains, stiff gains, an inertia ratio with a torque, and a vanishing gain."""
    from slider_gym import dynamics

    plants = {"default": [4.82, 0.11, 20.0, 20.0, 20.0], "aniso": [4.82, 0.11, 30.0, 40.0, 20.0],
              "stiff": [4.82, 0.11, 2800.0, 2800.0, 2800.0], "stiff_lin": [4.82, 0.11, 2800.0, 2800.0, 40.0],
              "inertia_torque": [4.82, 0.11, 20.0, 20.0, 20.0, 4.82, 0.1177, 0.0, 0.0, 0.004],
              "vanishing": [4.82, 0.11, 1e-9, 1e-9, 1e-9]}
    rng = np.random.default_rng(9)
    x = np.column_stack([rng.uniform(-3, 3, (n, 2)), rng.uniform(-1e3, 1e3, n), rng.uniform(-0.7, 0.7, (n, 3))])
    cmd = rng.uniform(-0.5, 0.5, (n, 3))
    out = {}
    for name, p in plants.items():
        p = np.array(p)
        co = dynamics.exact_coefficients(p, 0.01)
        res = np.array([dynamics.propagate_exact(x[i], cmd[i], co) for i in range(n)])
        out[f"plant/exact/{name}"] = digest(np.concatenate([co, res.ravel()]))
    return out

def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("out", type=Path, help="the JSON file of fingerprints to write")
    parser.add_argument("--states", type=int, default=100_000, help="projected states per config")
    parser.add_argument("--exact-plant", action="store_true",
                        help="add fingerprints of the exact plant integration (keys plant/exact/*; a revision "
                             "without slider_gym.dynamics.propagate_exact6 has none)")
    args = parser.parse_args(argv)
    res = shield_prints(args.states)
    res.update(vec_prints(400))
    res.update(plain_vec_prints(400))
    res.update(single_prints(600))
    if args.exact_plant:
        res.update(plant_prints(2000))
    args.out.write_text(json.dumps(res, indent=1, sort_keys=True))
    print("statuses per config (optimal, relaxed, fallback):")
    for k, v in res.items():
        if k.endswith("counts"):
            print(f"  {k:34s} {v}")
    print(f"wrote {args.out}")
    return res


if __name__ == "__main__":
    main()
