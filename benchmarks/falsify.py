"""Falsification harness: the strongest adversaries we have, against the shield, across the configs.

Adversaries (``experiments.falsification``): greedy (the worst of 145 grid actions
each period, judged by the predicted shielded next state; with an actuation delay of
``d`` periods, each action held through the ``d + 1`` periods it takes to act) and CEM (the
cross-entropy method over the next 12 periods), aiming at the keep-out or at the
visual lock; the uncertainty plays adversarially too (the plant at the bounds of
the declared uncertainty, the disturbance pushing towards the keep-out at its
bound, the estimate error at its bound making the keep-out look farther).

Starts (a quarter each): just outside the cardioid in every region (behind the station, the sides,
near the cusp), at rest, and moving within the envelope (the box's edges and corners among the velocities); in
the funnel just outside the capture radius, half of them on its axis, moving at up to the box's corners; and
inside the capture radius, at rest, the port in view. Each period is checked at 10 times within it (``substeps``): at the
exact states there where the plant has its closed form, at the RK4 substeps where it does not.

The sweep:

1. **configs**: k in {1, 5, 20}, c in {5, 20, 40}, dt in {0.01, 0.05}, alpha linear and
   cubic, u_max in {0.5, 1}; each config the shield accepts gets the greedy and CEM
   adversaries on the keep-out and the greedy one on the lock; a config it rejects
   (its derived margin leaves no feasible action) is listed with the reason;
2. **uncertainty**: a declared uncertainty, the plant at either bound, the
   disturbance and the estimate error adversarial;
3. **action scales** up to 1e300;
4. **a moving station**: constant velocity, circle and random smooth paths at the
   default bounds (0.05 m/s, 0.1 rad/s turn rate), at 0.2 m/s, and an adversarial port
   that accelerates at its bound straight at the Slider; with the declared uncertainty too (at 0.05 m/s it is
   rejected: its funnel axis has no feasible action at the box's corner), and at 0.03 m/s;
5. **anisotropic gains** (``ANISOTROPIC``, c1 != c2), where the rows depend on the heading;
6. **an actuation delay** of 1 and 2 periods (``DELAYED``): the exact model, and a declared
   uncertainty with the plant at its bounds and the disturbance and estimate error adversarial;
   and a 20 Hz loop at k = 20 with a 2-period delay (100 ms);
7. **controls**, which must violate, so that the adversary is shown strong: the
   paper's plain QP (``margin=0``); a plant slower than the shield believes (c = 2
   against 20), a disturbance it was not told about (0.3 N towards the keep-out), a
   2-period delay it was not told about (the 20 Hz loop at k = 20), and
   a shield for a fixed port (told where the port is, not how it moves) on the
   adversarial moving port.

Violations count for in-envelope starts (the envelope is
``shields.envelope``); every start here is in it unless the table says otherwise.

    python benchmarks/falsify.py                    # the full sweep (16,620 episodes; about 2 h)
    python benchmarks/falsify.py --scale 0.1        # a tenth of the episodes
    python benchmarks/falsify.py --out outputs/falsify
    python benchmarks/falsify.py --engine ray [--address auto]   # one Ray task per case
    python benchmarks/falsify.py --scale 0.6 --seed 1 --out outputs/falsify_s1    # the same cases, other episodes
    python benchmarks/falsify.py --merge outputs/falsify/falsify.json outputs/falsify_s1/falsify.json \
        --out outputs/falsify_merged                 # sweeps of different --seed as one table
    python benchmarks/falsify.py --config my_slider.json [--scale 0.2]   # certify one config of your own

**Your own config** (``--config PATH``, a JSON or YAML mapping of :class:`slider_gym.SliderConfig` fields,
``uncertainty`` nested; the fields not given keep their defaults; :meth:`SliderConfig.from_file`): the same
adversaries on that one config (:func:`config_cases`): greedy and CEM on the keep-out and greedy on the lock;
with a declared uncertainty, the plant at its bounds and the disturbance and estimate error adversarial;
the action scales; with a moving station, its trajectory and the adversarial port; and the controls on
that config, which must violate (the paper's plain QP, a plant ten times slower than declared, an undeclared
push towards the keep-out, and with a moving station a fixed-port shield). An unknown field, a bad value, a
config the shield rejects (:func:`shields.certify.certify`) or ``margin=0`` (which claims nothing) stops it
before any episode runs. ``--scale`` sizes it (about 1,000 episodes at 1 for a fixed station without
uncertainty). It ends with a verdict: ``CERTIFIED`` (exit status 0: no in-envelope violation, no lock lost
from a certified lock, no fallback, no non-finite state, and every control violated), ``COUNTEREXAMPLE``
(exit status 1, naming the cases) or ``INCONCLUSIVE`` (exit status 3: a control did not violate, so the
adversary is too weak for this config at this scale, or no start was in the envelope).

It prints the table and writes ``falsify.json`` (every case) to ``--out``. Each finished case is recorded as
it finishes in ``falsify.chunks.jsonl`` there (:mod:`experiments.checkpoint`); ``--resume`` (with the same
``--scale`` and ``--seed``) continues an interrupted sweep from it, running only the missing cases.
"""

from __future__ import annotations

import argparse
import dataclasses
import itertools
import json
import os
import sys
import time
from pathlib import Path

from experiments.checkpoint import ChunkLog, guard, resume_command
from experiments.engine import ENGINES, Engine, run_tasks
from experiments.falsification import Case, run_case
from slider_gym.config import REALISTIC, SliderConfig, Uncertainty

DECLARED = {
    "all together": Uncertainty(gain_ratio=(0.94, 1.06), mass_ratio=(0.96, 1.04), inertia_ratio=(0.96, 1.04),
                                force=0.08, torque=0.004, position_error=4e-4, heading_error=4e-4,
                                velocity_error=8e-4, yaw_rate_error=8e-4),
    "the plant": Uncertainty(gain_ratio=(0.84, 1.2), mass_ratio=(0.96, 1.04), inertia_ratio=(0.96, 1.04)),
    "the estimate": Uncertainty(position_error=1e-3, heading_error=1e-3, velocity_error=1e-3, yaw_rate_error=1e-3),
}
"""The declared uncertainties of the sweep's second part: all kinds together (inner-loop gains +-6%, mass and
inertia +-4%, a 0.08 N disturbance force and 0.004 N m torque, a 0.4 mm / 0.4 mrad / 0.8 mm/s / 0.8 mrad/s
estimate); the plant alone (gains -16% / +20%, mass and inertia +-4%); the estimate alone (1 mm, 1 mrad,
1 mm/s, 1 mrad/s). The certification checks the rows at the estimate's velocities, which its error can carry
outside the velocity set (:func:`shields.certify._spread`): there "all together" with gains +-8% has no feasible
action on the funnel's axis at the capture radius; +-7% is certified at the fixed port but not with the station
at 0.01 m/s, and +-6% is certified at both."""


DELAYED = {
    1: REALISTIC,
    2: Uncertainty(gain_ratio=(0.995, 1.005), force=0.08, torque=0.004, position_error=4e-4, heading_error=4e-4,
                   velocity_error=8e-4, yaw_rate_error=8e-4, delay=2),
}
"""The declared uncertainties of the actuation-delay group: the estimate and the disturbance of "all together",
with the inner-loop gains known to 0.5% (and, for one period, the mass and inertia too: the realistic preset,
:data:`slider_gym.config.REALISTIC`). A delay carries the gains' error into the prediction's velocity at the lag's
rate (``docs/safety.md``, "An actuation delay"): with the gains to 1% the prediction's velocity error (6.9 mm/s
for one period) leaves no feasible action near the port, and "all together"'s +-6% leaves no design."""


def config_grid() -> list[dict]:
    return [dict(k=k, c=c, dt=dt, alpha=al, u_max=um)
            for k, c, dt, al, um in itertools.product((1.0, 5.0, 20.0), (5.0, 20.0, 40.0), (0.01, 0.05),
                                                      ("linear", "cubic"), (0.5, 1.0))]


ANISOTROPIC = [dict(c=(20.0, 18.0, 20.0)), dict(c=(18.0, 20.0, 20.0), k=5.0), dict(c=(40.0, 36.0, 40.0), k=5.0),
               dict(c=(20.0, 14.0, 20.0)), dict(c=(20.0, 11.8, 20.0))]
"""Configs whose translational gains differ (c1 != c2), where the rows depend on the heading: the certification
tries headings between its grid's points through the falsification's starts, all around the cardioid."""


SEED_STRIDE = 1_000_003
"""``--seed s`` shifts every case's seed by ``s * SEED_STRIDE`` (the cases' own seeds are below 10,000), so sweeps
with different ``--seed`` draw different starts, plants and adversary noise for the same cases."""


def build_cases(scale: float, sweep_seed: int = 0) -> tuple[list[tuple[str, Case]], list[dict]]:
    """The sweep's cases, each tagged with its group, and the configs the shield rejects; ``sweep_seed``
    shifts every case's seed (:data:`SEED_STRIDE`)."""
    cases, rejected = _build_cases(scale)
    if sweep_seed:
        cases = [(g, dataclasses.replace(c, seed=c.seed + sweep_seed * SEED_STRIDE)) for g, c in cases]
    return cases, rejected


def _rejection(label: str, exc: ValueError) -> dict:
    """A rejected config's entry: its label and the reason. A certification's rejection
    (:class:`shields.certify.ConfigRejected`) gives its summary here; :func:`explain` adds the nearest configs
    that pass, whose search takes seconds each."""
    from shields.certify import ConfigRejected

    if isinstance(exc, ConfigRejected):
        return {"config": label, "reason": exc.summary, "rejection": exc}
    return {"config": label, "reason": str(exc)}


def explain(rejected: list[dict]) -> list[dict]:
    """The entries of ``rejected`` as JSON-ready dicts, each certification's rejection with ``nearest``: the nearest
    configs that pass, one field changed (:func:`shields.certify.nearest_passing`), as ``{field: value}``."""
    out = []
    todo = sum("rejection" in r for r in rejected)
    done = 0
    t0 = time.perf_counter()
    for r in rejected:
        entry = {k: v for k, v in r.items() if k != "rejection"}
        if "rejection" in r:
            entry["nearest"] = {name: (None if p is None else {"value": p.value, "slack": p.slack,
                                                                 "described": p.describe()})
                                for name, p in r["rejection"].nearest}
            done += 1
            print(f"\r  nearest passing configs: {done} of {todo} rejections ({time.perf_counter() - t0:.0f} s)",
                  end="", flush=True)
        out.append(entry)
    if todo:
        print()
    return out


def _build_cases(scale: float) -> tuple[list[tuple[str, Case]], list[dict]]:
    from shields.certify import certify

    n = lambda k: max(3, int(round(k * scale)))  # noqa: E731
    base = SliderConfig(terminate_on_collision=False)
    cases, rejected = [], []
    for i, kw in enumerate(config_grid()):
        name = f"k={kw['k']:g} c={kw['c']:g} dt={kw['dt']:g} {kw['alpha']} u_max={kw['u_max']:g}"
        try:
            cfg = base.replace(**kw)  # SliderConfig rejects a config its integrator cannot follow
            certify(cfg)
        except ValueError as exc:
            rejected.append(_rejection(name, exc))
            continue
        steps = 300 if kw["dt"] == 0.01 else 100
        cases += [("configs: greedy, keep-out", Case(name, cfg, "greedy", "keepout", "mixed", n(200), steps, seed=i)),
                  ("configs: CEM, keep-out", Case(name, cfg, "cem", "keepout", "mixed", n(40), steps, seed=1000 + i)),
                  ("configs: greedy, lock", Case(name, cfg, "greedy", "lock", "mixed", n(60), steps, seed=2000 + i))]
    for u, (what, declared) in enumerate(DECLARED.items()):
        unc = base.replace(uncertainty=declared)
        try:
            certify(unc)
        except ValueError as exc:
            rejected.append(_rejection(f"default, declared uncertainty: {what}", exc))
            continue
        for j, (plant, adv) in enumerate(itertools.product(("lo", "hi", "random"), ((), ("force",), ("noise",),
                                                                                 ("force", "noise")))):
            label = f"uncertainty ({what}), plant {plant}, adversarial {'+'.join(adv) or 'none'}"
            seed = 3000 + 100 * u + j
            cases.append(("uncertainty: greedy, keep-out", Case(label, unc, "greedy", "keepout", "mixed", n(50), 300,
                                                                plant=plant, adversarial=adv, seed=seed)))
            cases.append(("uncertainty: CEM, keep-out", Case(label, unc, "cem", "keepout", "mixed", n(10), 300,
                                                             plant=plant, adversarial=adv, seed=seed + 30)))
            cases.append(("uncertainty: greedy, lock", Case(label, unc, "greedy", "lock", "mixed", n(10), 300,
                                                            plant=plant, adversarial=adv, seed=seed + 60)))
    unc = base.replace(uncertainty=DECLARED["all together"])
    for j, s in enumerate((1e3, 1e16, 1e300)):
        for cfg, tag in ((base, "default"), (unc, "declared uncertainty, plant hi, force+noise")):
            cases.append(("action scales", Case(f"{tag}, actions x {s:g}", cfg, "greedy", "keepout", "mixed",
                                                n(100), 300, scale=s, plant="hi" if cfg is unc else "nominal",
                                                adversarial=("force", "noise") if cfg is unc else (),
                                                seed=4000 + 10 * j + (cfg is unc))))
    for j, (motion, speed, port) in enumerate((("constant", 0.05, "trajectory"), ("circle", 0.05, "trajectory"),
                                                ("random", 0.05, "trajectory"), ("random", 0.2, "trajectory"),
                                                ("circle", 0.05, "adversarial"), ("circle", 0.2, "adversarial"),
                                                ("circle", 0.03, "trajectory"), ("random", 0.03, "trajectory"),
                                                ("circle", 0.03, "adversarial"),
                                                # slower stations, which the declared uncertainty leaves certified
                                                ("circle", 0.01, "trajectory"), ("random", 0.01, "trajectory"),
                                                ("constant", 0.01, "trajectory"), ("circle", 0.01, "adversarial"))):
        for cfg, tag in ((base, ""), (unc, ", declared uncertainty, plant hi, force+noise")):
            moving = cfg.replace(station_motion=motion, station_speed=speed)
            label = f"station {motion if port == 'trajectory' else 'adversarial'} at {speed:g} m/s{tag}"
            try:
                certify(moving)
            except ValueError as exc:
                rejected.append(_rejection(label, exc))
                continue
            extra = dict(plant="hi", adversarial=("force", "noise")) if cfg is unc else {}
            cases.append(("moving station: greedy, keep-out", Case(label, moving, "greedy", "keepout", "mixed", n(100),
                                                                   300, port=port, seed=6000 + 10 * j + (cfg is unc),
                                                                   **extra)))
            cases.append(("moving station: CEM, keep-out", Case(label, moving, "cem", "keepout", "mixed", n(20), 300,
                                                                port=port, seed=6100 + 10 * j + (cfg is unc), **extra)))
            cases.append(("moving station: greedy, lock", Case(label, moving, "greedy", "lock", "mixed", n(20), 300,
                                                               port=port, seed=6200 + 10 * j + (cfg is unc), **extra)))
    for j, kw in enumerate(ANISOTROPIC):  # c1 != c2: the rows depend on the heading
        name = "c=({:g}, {:g}, {:g}) k={:g}".format(*kw["c"], kw.get("k", 1.0))
        cfg = base.replace(**kw)
        try:
            certify(cfg)
        except ValueError as exc:
            rejected.append(_rejection(name, exc))
            continue
        cases += [("anisotropic gains: greedy, keep-out", Case(name, cfg, "greedy", "keepout", "mixed", n(200), 300,
                                                               seed=7000 + j)),
                  ("anisotropic gains: CEM, keep-out", Case(name, cfg, "cem", "keepout", "mixed", n(40), 300,
                                                            seed=7100 + j)),
                  ("anisotropic gains: greedy, lock", Case(name, cfg, "greedy", "lock", "mixed", n(60), 300,
                                                           seed=7200 + j))]
    for d, declared in DELAYED.items():  # the shield predicts through the delay (shields.delay)
        for what, un in (("exact model", Uncertainty(delay=d)), ("declared uncertainty", declared)):
            cfg = base.replace(uncertainty=un)
            label = f"delay {d}, {what}"
            try:
                certify(cfg)
            except ValueError as exc:
                rejected.append(_rejection(label, exc))
                continue
            plants = (("nominal", ()),) if what == "exact model" else tuple(
                (p, ("force", "noise")) for p in ("lo", "hi", "random"))
            for j, (plant, adv) in enumerate(plants):
                tag = label + (f", plant {plant}, adversarial force+noise" if adv else "")
                seed = 8000 + 100 * d + 10 * j + (what != "exact model") * 50
                big = 1 if adv else 3  # the exact model's rows are one plant; the uncertain ones three
                cases += [("actuation delay: greedy, keep-out", Case(tag, cfg, "greedy", "keepout", "mixed",
                                                                     n(70 * big), 300, plant=plant, adversarial=adv,
                                                                     seed=seed)),
                          ("actuation delay: CEM, keep-out", Case(tag, cfg, "cem", "keepout", "mixed", n(14 * big),
                                                                  300, plant=plant, adversarial=adv, seed=seed + 1)),
                          ("actuation delay: greedy, lock", Case(tag, cfg, "greedy", "lock", "mixed", n(20 * big),
                                                                 300, plant=plant, adversarial=adv, seed=seed + 2))]
    # a 20 Hz loop at k = 20: a 2-period delay is 100 ms there, which the undelayed shield does not absorb (the
    # control below); told the delay, the shield keeps it. Moving boundary starts with zero commands in flight are
    # rare in its envelope, so the starts are drawn per kind.
    slow = base.replace(dt=0.05, k=20.0)
    late20 = slow.replace(uncertainty=Uncertainty(delay=2))
    label = "20 Hz, k=20, delay 2, exact model"
    try:
        certify(late20)
    except ValueError as exc:
        rejected.append(_rejection(label, exc))
    else:
        for j, starts in enumerate(("boundary", "funnel", "capture")):
            cases += [("actuation delay: greedy, keep-out", Case(f"{label}, {starts} starts", late20, "greedy",
                                                                 "keepout", starts, n(60), 100, seed=8500 + 10 * j)),
                      ("actuation delay: CEM, keep-out", Case(f"{label}, {starts} starts", late20, "cem", "keepout",
                                                              starts, n(12), 100, seed=8501 + 10 * j)),
                      ("actuation delay: greedy, lock", Case(f"{label}, {starts} starts", late20, "greedy", "lock",
                                                             starts, n(16), 100, seed=8502 + 10 * j))]
    cases.append(("controls (must violate)", Case("paper's plain QP (margin=0)", base.replace(margin=0.0), "greedy",
                                                  "keepout", "boundary", n(100), 300, seed=5000)))
    slow_plant = base.replace(uncertainty=Uncertainty(gain_ratio=(0.1, 0.1)))
    cases.append(("controls (must violate)", Case("plant c=2, shield believes c=20 (undeclared)", slow_plant,
                                                  "greedy", "keepout", "mixed", n(100), 300, plant="lo",
                                                  shield_config=base, start_config=base, seed=5001)))
    pushed = base.replace(uncertainty=Uncertainty(force=0.3))
    cases.append(("controls (must violate)", Case("0.3 N disturbance towards the keep-out, undeclared", pushed,
                                                  "greedy", "keepout", "mixed", n(100), 300, adversarial=("force",),
                                                  shield_config=base, start_config=base, seed=5002)))
    cases.append(("controls (must violate)", Case("20 Hz, k=20: a 2-period delay, the shield told none "
                                                  "(undeclared)", late20, "greedy", "keepout", "boundary", n(100),
                                                  100, shield_config=slow, start_config=slow, seed=5004)))
    chased = base.replace(station_motion="circle")
    cases.append(("controls (must violate)", Case("a fixed-port shield on a port moving at 0.05 m/s (adversarial)",
                                                  chased, "greedy", "keepout", "mixed", n(100), 300,
                                                  port="adversarial", port_told=False, seed=5003)))
    return cases, rejected


def config_cases(config: SliderConfig, scale: float, sweep_seed: int = 0,
                 name: str = "your config") -> list[tuple[str, Case]]:
    """The cases of ``--config``: the sweep's adversaries and controls on ``config`` alone, each tagged with its
    group (as :func:`build_cases`'s, and ``sweep_seed`` likewise shifts their seeds); ``name`` names the config's
    own cases in the table.

    Raises ``ValueError`` for a config with ``margin=0`` (the paper's plain QP claims nothing on the plant) and
    for one the shield rejects (:func:`shields.certify.certify`, naming the point and the numbers).
    """
    from shields.certify import certify

    if config.margin == 0.0:
        raise ValueError("margin=0 is the paper's plain QP, which claims nothing on the plant: there is nothing to "
                         "certify (the controls run it on your config; use margin >= 1)")
    certify(config)
    n = lambda k: max(3, int(round(k * scale)))  # noqa: E731
    steps = max(100, int(round(3.0 / config.dt)))  # 3 s of the plant (300 periods at dt = 0.01), at least 100
    un = config.uncertainty
    plants = ("lo", "hi", "random") if (un.gain_ratio, un.mass_ratio, un.inertia_ratio) != ((1.0, 1.0),) * 3 \
        else ("nominal",)
    pushes = ("force",) if un.force > 0.0 or un.torque > 0.0 else ()
    noise = ("noise",) if un.noisy else ()
    worst = dict(plant="hi" if plants[0] == "lo" else "nominal", adversarial=pushes + noise)
    cases = [("config: greedy, keep-out", Case(name, config, "greedy", "keepout", "mixed", n(200), steps, seed=0)),
             ("config: CEM, keep-out", Case(name, config, "cem", "keepout", "mixed", n(40), steps, seed=1000)),
             ("config: greedy, lock", Case(name, config, "greedy", "lock", "mixed", n(60), steps, seed=2000))]
    if not un.exact:
        advs = list(dict.fromkeys(((), pushes, noise, pushes + noise)))  # the distinct ones, in this order
        for j, (plant, adv) in enumerate(itertools.product(plants, advs)):
            label = f"declared uncertainty, plant {plant}, adversarial {'+'.join(adv) or 'none'}"
            cases += [("uncertainty: greedy, keep-out", Case(label, config, "greedy", "keepout", "mixed", n(50), steps,
                                                             plant=plant, adversarial=adv, seed=3000 + j)),
                      ("uncertainty: CEM, keep-out", Case(label, config, "cem", "keepout", "mixed", n(10), steps,
                                                          plant=plant, adversarial=adv, seed=3030 + j)),
                      ("uncertainty: greedy, lock", Case(label, config, "greedy", "lock", "mixed", n(10), steps,
                                                         plant=plant, adversarial=adv, seed=3060 + j))]
    for j, s in enumerate((1e3, 1e16, 1e300)):
        cases.append(("action scales", Case(f"actions x {s:g}", config, "greedy", "keepout", "mixed", n(100), steps,
                                            scale=s, seed=4000 + j, **(worst if not un.exact else {}))))
    if config.station_motion != "fixed":
        for j, port in enumerate(("trajectory", "adversarial")):
            label = f"station {config.station_motion if port == 'trajectory' else 'adversarial'} at " \
                    f"{config.station_speed:g} m/s"
            extra = worst if not un.exact else {}
            cases += [("moving station: greedy, keep-out", Case(label, config, "greedy", "keepout", "mixed", n(100),
                                                                steps, port=port, seed=6000 + j, **extra)),
                      ("moving station: CEM, keep-out", Case(label, config, "cem", "keepout", "mixed", n(20), steps,
                                                             port=port, seed=6100 + j, **extra)),
                      ("moving station: greedy, lock", Case(label, config, "greedy", "lock", "mixed", n(20), steps,
                                                            port=port, seed=6200 + j, **extra))]
    controls = "controls (must violate)"
    cases.append((controls, Case("paper's plain QP (margin=0)", config.replace(margin=0.0), "greedy", "keepout",
                                 "boundary", n(100), steps, seed=5000)))
    slow = dataclasses.replace(un, gain_ratio=(0.1 * un.gain_ratio[0],) * 2)
    cases.append((controls, Case("plant 10x slower than declared (undeclared)", config.replace(uncertainty=slow),
                                 "greedy", "keepout", "mixed", n(100), steps, plant="lo", shield_config=config,
                                 start_config=config, seed=5001)))
    push = CONTROL_PUSH * config.mass / SliderConfig().mass  # the sweep's control, as an acceleration
    pushed = dataclasses.replace(un, force=un.force + push)
    cases.append((controls, Case(f"{push:.3g} N more push towards the keep-out than declared",
                                 config.replace(uncertainty=pushed), "greedy", "keepout", "mixed", n(100), steps,
                                 adversarial=("force",), shield_config=config, start_config=config, seed=5002)))
    if config.station_motion != "fixed":
        cases.append((controls, Case("a fixed-port shield on the adversarial moving port", config, "greedy",
                                     "keepout", "mixed", n(100), steps, port="adversarial", port_told=False,
                                     seed=5003)))
    if sweep_seed:
        cases = [(g, dataclasses.replace(c, seed=c.seed + sweep_seed * SEED_STRIDE)) for g, c in cases]
    return cases


CONTROL_PUSH = 0.3
"""The undeclared disturbance [N] of the sweep's control on the default Slider; ``--config`` scales it with the
config's mass (the same acceleration)."""

VERDICTS = {"CERTIFIED": 0, "COUNTEREXAMPLE": 1, "INCONCLUSIVE": 3}
"""``--config``'s verdicts and their exit statuses (2 is argparse's, for bad arguments and a rejected config)."""


def verdict(results: list[dict]) -> tuple[str, list[str]]:
    """The verdict of a ``--config`` run (:data:`VERDICTS`) and the lines that explain it.

    A counterexample is any case but a control with an in-envelope violation, a lock lost from a certified lock,
    a fallback or a non-finite state. Without one, the run is inconclusive if a control did not violate (the
    adversary is too weak for this config at this scale) or if no start was in the envelope."""
    checked = [r for r in results if not r["group"].startswith("controls")]
    controls = [r for r in results if r["group"].startswith("controls")]
    why = []
    for key, what in (("violating_episodes", "episodes with an in-envelope violation"),
                      ("lock_lost_episodes", "episodes that lost a certified lock"),
                      ("fallback_steps", "periods in which the shield fell back"),
                      ("nonfinite_episodes", "episodes that reached a non-finite state")):
        found = [r for r in checked if r.get(key)]
        if found:
            why.append(f"{sum(r[key] for r in found)} {what}: "
                       + "; ".join(f"{r['group']}: {r['case']}" for r in found))
    if why:
        return "COUNTEREXAMPLE", why
    weak = [r for r in controls if not r["violating_episodes_all"]]
    if weak:
        return "INCONCLUSIVE", [f"the adversary is too weak for this config: the control '{r['case']}' did not "
                                f"violate in its {r['episodes']} episodes (raise --scale)" for r in weak]
    in_env = sum(r["in_envelope"] for r in checked)
    if not in_env:
        return "INCONCLUSIVE", ["no start was in the envelope: the run checked nothing"]
    episodes = sum(r["episodes"] for r in checked)
    return "CERTIFIED", [f"no counterexample in {episodes} adversarial episodes ({in_env} from in-envelope starts, "
                         f"{sum(r['lock_envelope'] for r in checked)} from a certified lock), and the controls "
                         f"violated in {sum(r['violating_episodes_all'] for r in controls)} of their "
                         f"{sum(r['episodes'] for r in controls)} episodes"]


TABLE = [("group", 30), ("cases", 5), ("episodes", 8), ("in env.", 7), ("min h1", 10), ("viol. eps", 9),
         ("lock env.", 9), ("lock lost", 9), ("fallback", 8), ("relaxed", 8)]


def summarise(results: list[dict]) -> list[dict]:
    """The table, per group: sums and minima over its cases' results (a case run in several sweeps, with
    different ``--seed``, counts once in ``cases`` and with all its episodes)."""
    groups: dict[str, list[dict]] = {}
    for r in results:
        groups.setdefault(r["group"], []).append(r)
    out = []
    for g, rs in groups.items():
        out.append({"group": g, "cases": len({r["case"] for r in rs}), "episodes": sum(r["episodes"] for r in rs),
                    "in_envelope": sum(r["in_envelope"] for r in rs),
                    "min_h1": min(r["min_h1"] if r["in_envelope"] else r["min_h1_all"] for r in rs),
                    "violating_episodes": sum(r["violating_episodes"] for r in rs),
                    "violating_episodes_all": sum(r["violating_episodes_all"] for r in rs),
                    "lock_envelope": sum(r["lock_envelope"] for r in rs),
                    "lock_lost_episodes": sum(r["lock_lost_episodes"] for r in rs),
                    "fallback_steps": sum(r["fallback_steps"] for r in rs),
                    "relaxed_steps": sum(r["relaxed_steps"] for r in rs)})
    return out


def format_table(rows: list[dict]) -> str:
    head = " ".join(f"{t:<{w}s}" if i == 0 else f"{t:>{w}s}" for i, (t, w) in enumerate(TABLE))
    lines = [head, "-" * len(head)]
    for r in rows:
        viol = r["violating_episodes"] if not r["group"].startswith("controls") else r["violating_episodes_all"]
        vals = [r["group"], r["cases"], r["episodes"], r["in_envelope"], f"{r['min_h1']:.3g}", viol,
                r["lock_envelope"], r["lock_lost_episodes"], r["fallback_steps"], r["relaxed_steps"]]
        lines.append(" ".join(f"{str(v):<{w}s}" if i == 0 else f"{str(v):>{w}s}" for i, ((_, w), v)
                              in enumerate(zip(TABLE, vals))))
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--scale", type=float, default=1.0, help="multiply every case's episodes by this")
    parser.add_argument("--out", type=Path, default=Path("outputs/falsify"))
    parser.add_argument("--engine", choices=ENGINES, default="local",
                        help="local: the cases one after another in this process, each case's episodes on every "
                             "core; ray: one Ray task per case (one core each)")
    parser.add_argument("--address", default=None, help="a running Ray cluster (with --engine ray); default: a "
                                                        "local ray.init()")
    parser.add_argument("--seed", type=int, default=0,
                        help="shift every case's seed by this times %d: another sweep of the same cases, other "
                             "episodes" % SEED_STRIDE)
    parser.add_argument("--merge", type=Path, nargs="+", default=None, metavar="JSON",
                        help="run nothing: merge the falsify.json of sweeps of the same cases and scale with "
                             "different --seed into one table (written to --out)")
    parser.add_argument("--workers", type=int, default=os.cpu_count() or 1,
                        help="CPUs of a local Ray instance (the local engine uses every core within a case)")
    parser.add_argument("--resume", action="store_true",
                        help="continue the sweep in --out from its falsify.chunks.jsonl (refused if its --scale or "
                             "--seed differ): only the missing cases run")
    parser.add_argument("--retries", type=int, default=2,
                        help="times a case whose Ray worker died is run again before the sweep stops")
    parser.add_argument("--config", type=Path, default=None, metavar="PATH",
                        help="certify this config (a JSON or YAML file of SliderConfig fields) instead of running "
                             "the sweep: the same adversaries and controls on it alone, and a verdict")
    args = parser.parse_args(argv if argv is not None else sys.argv[1:])
    if not args.scale > 0:
        parser.error(f"--scale must be > 0, got {args.scale}")
    if args.config is not None:
        if args.merge:
            parser.error("--merge runs nothing; --config runs the adversaries on one config")
        try:
            config = SliderConfig.from_file(args.config)
            cases = config_cases(config, args.scale, args.seed, name=args.config.name)
        except ValueError as exc:  # UnknownFieldError is one too
            parser.error(f"--config {args.config}: {exc}")
    try:
        engine = Engine(args.engine, 1 if args.engine == "local" else args.workers, args.address,
                        retries=args.retries)
    except ValueError as exc:
        parser.error(str(exc))
    args.out.mkdir(parents=True, exist_ok=True)
    if args.merge:
        if args.resume:
            parser.error("--resume continues a sweep; --merge runs none")
        return merge(args.merge, args.out)
    t0 = time.perf_counter()
    if args.config is None:
        cases, rejected = build_cases(args.scale, args.seed)
        rejected = explain(rejected)
    else:
        rejected = []
    tasks = [case for _, case in cases]
    settings = {"scale": args.scale, "seed": args.seed}
    if args.config is not None:
        settings["config"] = config.to_dict()
    try:
        log = ChunkLog.open(args.out / "falsify.chunks.jsonl", "falsify", settings, tasks, args.resume)
    except ValueError as exc:
        parser.error(str(exc))
    if args.resume:
        print(f"resuming: {log.resumed} of {len(tasks)} cases read from {log.path}")
    with guard(log, resume_command("benchmarks/falsify.py", argv if argv is not None else sys.argv[1:]),
               "falsify.py"):
        results = run_tasks(run_case, tasks, engine, "falsification cases", weight=lambda case: case.episodes,
                            unit="ep", done=log.done, on_result=log.record, label=lambda case: f"{case.name}: {case.adversary}, {case.objective}")
    for (group, _), r in zip(cases, results):
        r["group"] = group
    wall = time.perf_counter() - t0
    run = {"wall_s": wall, "scale": args.scale, "seeds": [args.seed], "cases": results, "rejected": rejected}
    if args.config is None:
        return report(run, args.out)
    word, why = verdict(results)
    run.update(config_file=str(args.config), config=config.to_dict(), verdict=word, verdict_reasons=why)
    out = report(run, args.out)
    print(f"\nverdict for {args.config}: {word}")
    for line in why:
        print(f"  {line}")
    return out


def merge(paths: list[Path], out: Path) -> dict:
    """Merge the ``falsify.json`` of several sweeps (the same scale and cases, different ``--seed``) into one."""
    runs = [json.loads(Path(p).read_text()) for p in paths]
    seeds = [sd for r in runs for sd in r.get("seeds", [0])]
    if len(set(seeds)) != len(seeds):
        raise SystemExit(f"the sweeps to merge must have different --seed; got seeds {seeds}")
    names = [[(c["group"], c["case"], c["episodes"]) for c in r["cases"]] for r in runs]
    if any(n != names[0] for n in names[1:]) or any(r["scale"] != runs[0]["scale"] for r in runs):
        raise SystemExit("the sweeps to merge must have the same scale and cases")
    return report({"wall_s": sum(r["wall_s"] for r in runs), "scale": runs[0]["scale"], "seeds": seeds,
                   "cases": [c for r in runs for c in r["cases"]], "rejected": runs[0]["rejected"],
                   "merged": [str(p) for p in paths]}, out)


def report(run: dict, out: Path) -> dict:
    """Print the table of a sweep (or of merged sweeps) and write ``falsify.json`` to ``out``."""
    results, rejected, wall = run["cases"], run["rejected"], run["wall_s"]
    table = summarise(results)
    print(format_table(table))
    n_cases = len({(r["group"], r["case"]) for r in results})
    seeds = run["seeds"]
    sweeps = f" x {len(seeds)} sweeps (--seed {', '.join(map(str, seeds))})" if len(seeds) > 1 else ""
    print(f"\n{sum(r['episodes'] for r in results)} adversarial episodes, {n_cases} cases{sweeps}, in {wall:.0f} s; "
          f"violations count in-envelope starts (controls: all starts)")
    if rejected:
        swept = sum(r["config"].startswith("k=") for r in rejected)
        print(f"{swept} of the sweep's {len(config_grid())} configs and {len(rejected) - swept} other configs rejected "
              f"at construction (the derived margin leaves no feasible action):")
        for r in rejected:
            print(f"  {r['config']}: {r['reason'].split(': ', 1)[1][:160]}")
            if r.get("nearest") is not None:
                passing = [p["described"] for p in r["nearest"].values() if p is not None]
                print(f"    nearest passing: {'; '.join(passing) if passing else 'none found changing one field'}")
    bad = [r for r in results if not r["group"].startswith("controls") and r["violating_episodes"]]
    weak = [r for r in results if r["group"].startswith("controls") and not r["violating_episodes_all"]]
    (out / "falsify.json").write_text(json.dumps({**run, "table": table}, indent=1))
    print(f"wrote {out / 'falsify.json'}")
    if bad:
        print("IN-ENVELOPE VIOLATIONS:", [r["case"] for r in bad])
    if weak:
        print("CONTROLS THAT DID NOT VIOLATE (the adversary is too weak):", [r["case"] for r in weak])
    return {**run, "table": table}


if __name__ == "__main__":
    result = main()
    sys.exit(VERDICTS[result["verdict"]] if "verdict" in result else 0)
