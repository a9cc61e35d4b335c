#!/usr/bin/env python3
"""Peer benchmark for selfwire's field solver, using py-pde (PyPI: py-pde).

Solves, with py-pde's explicit Euler stepper at a fixed time step,

    dc/dt = D * laplace(c) - lam * c

on an N x N grid of unit cells (lattice units, dx = 1) with Neumann (no-flux)
boundaries on all sides, from the uniform state c = 1, up to t_end = steps * dt.
This is the problem `selfwire bench sim` times (src/sim/bench.rs:
`field_updates_per_s`, n = 200, 400 steps, D dt / dx^2 = 0.25, decay 0.0005).

Timing: the numba stepper is built and compiled by one warm-up step on a
throw-away copy of the state; only the following full run is timed (best of
`--repeats` runs, each from a fresh c = 1). No tracker, progress bar or
storage is involved: the compiled stepper is called directly.

stdout: exactly one JSON line. stderr: diagnostics (compile time, step count,
relative error of the mean against the exact c(t) = exp(-lam t)).
Errors: message on stderr, non-zero exit.

Install: pip install py-pde   (pulls numba, numpy, scipy, sympy, matplotlib)
"""
import argparse
import json
import math
import sys
import time


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--n", type=int, default=200, help="grid side, cells")
    ap.add_argument("--d", type=float, default=1.0, help="diffusivity D (dx = 1)")
    ap.add_argument("--lam", type=float, default=0.0005, help="decay rate lam")
    ap.add_argument("--dt", type=float, default=0.25, help="fixed time step")
    ap.add_argument("--steps", type=int, default=400, help="number of Euler steps")
    ap.add_argument("--repeats", type=int, default=1,
                    help="timed runs; the fastest is reported (selfwire uses best of 3)")
    ap.add_argument("--backend", default="numba", choices=["numba", "numpy"],
                    help="py-pde backend")
    ap.add_argument("--corner-weight", type=float, default=0.0,
                    help="py-pde 2d Laplacian corner weight: 0 = five-point (default); "
                         "1/3 = nine-point with edge 2/3, corner 1/6, the weights "
                         "selfwire's field solver uses")
    ap.add_argument("--threads", type=int, default=None,
                    help="numba threads (default: numba's default, all cores). py-pde "
                         "only parallelises grids with >= 65536 cells")
    a = ap.parse_args()
    if a.n < 1 or a.steps < 1 or a.dt <= 0 or a.repeats < 1:
        print("pypde_field: need n >= 1, steps >= 1, dt > 0, repeats >= 1", file=sys.stderr)
        return 2
    if a.d * a.dt > 0.25 * (1 + 1e-12) and a.corner_weight == 0.0:
        print(f"pypde_field: warning: D dt / dx^2 = {a.d * a.dt} > 0.25, "
              "explicit Euler is unstable", file=sys.stderr)

    try:
        import numba
        import numpy as np
        import pde
    except ImportError as e:
        print(f"pypde_field: {e}; install with `pip install py-pde`", file=sys.stderr)
        return 3

    if a.threads is not None:
        numba.set_num_threads(a.threads)
    pde.config["operators.cartesian.laplacian_2d_corner_weight"] = a.corner_weight

    n, dt, steps = a.n, a.dt, a.steps
    t_end = steps * dt
    grid = pde.UnitGrid([n, n], periodic=False)  # cell size 1
    eq = pde.PDE({"c": f"{a.d!r} * laplace(c) - {a.lam!r} * c"}, bc={"derivative": 0})
    state0 = pde.ScalarField(grid, 1.0, dtype=np.float64)

    # Fixed-step explicit Euler (what solve(solver="explicit", dt=..., adaptive=False)
    # builds; `ExplicitSolver` is deprecated in favour of `EulerSolver` since 0.5x).
    solver = pde.EulerSolver(eq, backend=a.backend, adaptive=False)
    t0 = time.perf_counter()
    stepper = solver.make_stepper(state0, dt=dt)
    warm = state0.copy()
    stepper(warm, 0.0, dt)  # one step: triggers numba compilation
    compile_s = time.perf_counter() - t0

    best, final = math.inf, None
    for _ in range(a.repeats):
        state = state0.copy()
        steps_before = solver.info["steps"]
        t1 = time.perf_counter()
        t_reached = stepper(state, 0.0, t_end)
        el = time.perf_counter() - t1
        done = solver.info["steps"] - steps_before
        if done != steps:
            print(f"pypde_field: stepper did {done} steps, expected {steps}", file=sys.stderr)
            return 4
        if el < best:
            best, final = el, state

    data = final.data
    if data.dtype != np.float64 or not np.all(np.isfinite(data)):
        print(f"pypde_field: bad result (dtype {data.dtype}, finite={np.all(np.isfinite(data))})",
              file=sys.stderr)
        return 5
    mean = float(data.mean())
    exact = math.exp(-a.lam * t_end)
    euler = (1.0 - a.lam * dt) ** steps  # what explicit Euler gives for a uniform state
    spread = float(data.max() - data.min())
    print(f"pypde_field: py-pde {pde.__version__}, numba {numba.__version__}, "
          f"backend {a.backend}, threads {numba.get_num_threads()}, "
          f"laplace prange-compiled {n * n >= pde.config['backend.numba.multithreading_threshold']} (py-pde threshold 65536 cells), "
          f"corner weight {a.corner_weight:g}", file=sys.stderr)
    print(f"pypde_field: build + compile (excluded) {compile_s:.2f} s; timed {steps} steps "
          f"to t = {t_reached:g} in {best:.4f} s (best of {a.repeats})", file=sys.stderr)
    print(f"pypde_field: mean c = {mean:.12g}; exact exp(-lam t) = {exact:.12g}, "
          f"rel err {abs(mean - exact) / exact:.3e}; vs (1 - lam dt)^steps "
          f"rel err {abs(mean - euler) / euler:.3e}; max - min = {spread:.3e}", file=sys.stderr)

    out = {
        "peer": "py-pde",
        "version": pde.__version__,
        "n": n,
        "steps": steps,
        "dt": dt,
        "seconds": best,
        "site_updates_per_s": n * n * steps / best,
        "dtype": "float64",
        "backend": a.backend,
        "compile_excluded": True,
        "stencil": "five-point" if a.corner_weight == 0.0 else f"nine-point(w={a.corner_weight:g})",
        "threads": numba.get_num_threads(),
    }
    print(json.dumps(out))
    return 0


if __name__ == "__main__":
    try:
        sys.exit(main())
    except Exception as e:  # any py-pde/numba failure: message to stderr, non-zero exit
        print(f"pypde_field: error: {type(e).__name__}: {e}", file=sys.stderr)
        sys.exit(1)
