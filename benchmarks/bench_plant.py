"""The plant's cost and accuracy per control period: RK4 (``substeps`` steps) against the exact path.

For each gain, in one run and side by side:

- **time**: ns per period of ``slider_gym.dynamics.propagate_body6`` (RK4) and of ``propagate_exact6`` (the
  closed-form lags, the product-Gauss position), each a compiled loop over ``--periods`` periods of random
  held commands; the rounds alternate between the two and the best round of each counts, so that a load
  that comes and goes does not favour one; the ratio RK4 / exact;
- **accuracy**: the largest error of each over ``--starts`` starts x ``--steps`` periods of random commands,
  against a reference restarted each period from its own state (position [m], heading [rad], velocities
  [m/s, rad/s]): DOP853 at rtol 1e-13, or above ``c dt = 5`` (where DOP853 needs c dt steps) the lags'
  closed forms with the position by QUADPACK (tolerance 1e-15). Where RK4 diverges (c dt / substeps >
  2.785) its error is ``inf``.

Also the cost of the coefficients (``exact_coefficients_into``, once per plant and period length).

Usage::

    python benchmarks/bench_plant.py                  # c = 20 and 2800
    python benchmarks/bench_plant.py --gains 20 280 2800 1e6 --periods 400000
"""
from __future__ import annotations

import argparse
import math
import sys
import time
import warnings
from pathlib import Path

import numpy as np
from numba import njit
from scipy.integrate import IntegrationWarning, quad, solve_ivp

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))  # this checkout's packages, as bench_ppo.py

from slider_gym import dynamics as d  # noqa: E402

M, IZZ = 4.82, 0.11
STIFF = 5.0
"""Above this ``c dt`` the accuracy reference is the closed form with a quadrature, not DOP853."""


@njit(cache=True)
def _run_rk4(x0, cmds, dt, substeps, params, out):
    x = x0.copy()
    for i in range(cmds.shape[0]):
        r = d.propagate_body6(x, cmds[i, 0], cmds[i, 1], cmds[i, 2], dt, substeps, params)
        for j in range(6):
            x[j] = r[j]
    out[:] = x


@njit(cache=True)
def _run_exact(x0, cmds, coeffs, out):
    x = x0.copy()
    for i in range(cmds.shape[0]):
        r = d.propagate_exact6(x, cmds[i, 0], cmds[i, 1], cmds[i, 2], coeffs)
        for j in range(6):
            x[j] = r[j]
    out[:] = x


@njit(cache=True)
def _run_coefficients(params, dt, n, out):
    for i in range(n):
        d.exact_coefficients_into(params, dt * (1.0 + 1e-9 * i), out)


def _rhs(th0, cmd, p):
    m, izz, c1, c2, c3 = p
    cx, cy, cw = cmd

    def f(_t, y):
        c, s = math.cos(th0 + y[2]), math.sin(th0 + y[2])
        vx, vy, w = y[3], y[4], y[5]
        fx, fy = m * (-vy * w - c1 * (vx - cx)), m * (vx * w - c2 * (vy - cy))
        return [vx * c - vy * s, vx * s + vy * c, w, w * vy + fx / m, -w * vx + fy / m, -c3 * (w - cw)]

    return f


def _closed_form(x, cmd, p, dt):
    """The state after ``dt`` from the lags' closed forms (written out here), the position by QUADPACK with
    breakpoints at the lags' time constants: the reference where an explicit solver would need c dt steps."""
    _, _, c1, c2, c3 = p
    cx, cy, cw = cmd
    th = lambda s: x[2] + cw * s + (x[5] - cw) * (-math.expm1(-c3 * s)) / c3  # noqa: E731
    vx = lambda s: cx + (x[3] - cx) * math.exp(-c1 * s)  # noqa: E731
    vy = lambda s: cy + (x[4] - cy) * math.exp(-c2 * s)  # noqa: E731
    cuts = sorted({q / c for c in (c1, c2, c3) for q in (0.25, 1, 4, 16, 64) if q / c < dt})
    fx = lambda s: math.cos(th(s)) * vx(s) - math.sin(th(s)) * vy(s)  # noqa: E731
    fy = lambda s: math.sin(th(s)) * vx(s) + math.cos(th(s)) * vy(s)  # noqa: E731
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", IntegrationWarning)  # QUADPACK at 1e-15 reports its own rounding
        dx = quad(fx, 0.0, dt, points=cuts or None, epsabs=1e-17, epsrel=1e-15, limit=200)[0]
        dy = quad(fy, 0.0, dt, points=cuts or None, epsabs=1e-17, epsrel=1e-15, limit=200)[0]
    return np.array([x[0] + dx, x[1] + dy, th(dt), vx(dt), vy(dt), cw + (x[5] - cw) * math.exp(-c3 * dt)])


def _reference(x, cmd, p, dt):
    if max(p[2:5]) * dt > STIFF:
        return _closed_form(x, cmd, p, dt)
    sol = solve_ivp(_rhs(x[2], cmd, p), (0.0, dt), [0.0, 0.0, 0.0, x[3], x[4], x[5]], method="DOP853",
                    rtol=1e-13, atol=1e-16)
    y = sol.y[:, -1]
    return np.array([x[0] + y[0], x[1] + y[1], x[2] + y[2], y[3], y[4], y[5]])


def accuracy(p, dt, substeps, starts, steps, seed=0):
    """The largest (position, heading, velocity) errors of RK4 and of the exact path against DOP853."""
    co = d.exact_coefficients(p, dt)
    rng = np.random.default_rng(seed)
    err = {"rk4": np.zeros(3), "exact": np.zeros(3)}
    for _ in range(starts):
        ref = np.array([*rng.uniform(-3, 3, 2), rng.uniform(-np.pi, np.pi), *rng.uniform(-0.5, 0.5, 3)])
        x = {"rk4": ref.copy(), "exact": ref.copy()}
        for _ in range(steps):
            cmd = rng.uniform(-0.5, 0.5, 3)
            ref = _reference(ref, cmd, p, dt)
            with np.errstate(all="ignore"):
                x["rk4"] = d.propagate_body(x["rk4"], cmd, dt, substeps, p)
            x["exact"] = d.propagate_exact(x["exact"], cmd, co)
            for k in x:
                e = np.abs(x[k] - ref)
                e = np.where(np.isfinite(e), e, np.inf)
                err[k] = np.maximum(err[k], [e[:2].max(), e[2], e[3:].max()])
            if not np.all(np.isfinite(x["rk4"])):
                x["rk4"] = ref.copy()  # diverged: keep the rest of the comparison going
    return err


def timing(p, dt, substeps, periods, rounds, seed=1):
    """ns per period of RK4 and of the exact path, the best of ``rounds`` alternating rounds."""
    rng = np.random.default_rng(seed)
    cmds = rng.uniform(-0.5, 0.5, (periods, 3))
    x0 = np.array([1.0, -2.0, 0.3, 0.1, -0.1, 0.2])
    co = d.exact_coefficients(p, dt)
    out = np.empty(6)
    with np.errstate(all="ignore"):
        _run_rk4(x0, cmds[:10], dt, substeps, p, out)
        _run_exact(x0, cmds[:10], co, out)
        best = {"rk4": math.inf, "exact": math.inf}
        for _ in range(rounds):
            t0 = time.perf_counter()
            _run_rk4(x0, cmds, dt, substeps, p, out)
            best["rk4"] = min(best["rk4"], (time.perf_counter() - t0) / periods * 1e9)
            t0 = time.perf_counter()
            _run_exact(x0, cmds, co, out)
            best["exact"] = min(best["exact"], (time.perf_counter() - t0) / periods * 1e9)
    buf = np.empty(d.N_EXACT)
    _run_coefficients(p, dt, 10, buf)
    n = 20000
    t0 = time.perf_counter()
    _run_coefficients(p, dt, n, buf)
    best["coefficients"] = (time.perf_counter() - t0) / n * 1e9
    return best


def main(argv: list[str] | None = None) -> list[dict]:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--gains", type=float, nargs="+", default=[20.0, 2800.0], help="inner-loop gains c [1/s]")
    parser.add_argument("--dt", type=float, default=0.01, help="control period [s]")
    parser.add_argument("--substeps", type=int, default=10, help="RK4 substeps per period")
    parser.add_argument("--periods", type=int, default=200_000, help="periods per timing round")
    parser.add_argument("--rounds", type=int, default=7, help="alternating timing rounds (the best counts)")
    parser.add_argument("--starts", type=int, default=6, help="starts of the accuracy check")
    parser.add_argument("--steps", type=int, default=300, help="periods per start of the accuracy check")
    args = parser.parse_args(argv)
    rows = []
    print(f"dt = {args.dt} s, RK4 with {args.substeps} substeps; accuracy over {args.starts} starts x "
          f"{args.steps} periods against DOP853 (rtol 1e-13), or the closed form and QUADPACK above c dt = "
          f"{STIFF:g}; time: best of {args.rounds} alternating rounds of {args.periods} periods")
    print(f"{'c [1/s]':>9} {'method':>6} {'ns/period':>10} {'RK4/exact':>10} {'position [m]':>13} "
          f"{'heading [rad]':>14} {'velocity':>10}")
    for c in args.gains:
        p = np.array([M, IZZ, c, c, c])
        t = timing(p, args.dt, args.substeps, args.periods, args.rounds)
        e = accuracy(p, args.dt, args.substeps, args.starts, args.steps)
        for k in ("rk4", "exact"):
            ratio = f"{t['rk4'] / t['exact']:.2f}x" if k == "exact" else ""
            print(f"{c:9.6g} {k:>6} {t[k]:10.1f} {ratio:>10} {e[k][0]:13.2e} {e[k][1]:14.2e} {e[k][2]:10.2e}")
            rows.append({"c": c, "method": k, "ns_per_period": t[k], "position": e[k][0], "heading": e[k][1],
                         "velocity": e[k][2]})
        print(f"{'':9} {'':>6} coefficients (once per plant and period): {t['coefficients']:.0f} ns")
    return rows


if __name__ == "__main__":
    main()
