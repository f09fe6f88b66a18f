#!/usr/bin/env python3
"""Straightforward numpy/scipy/scikit-image implementation of the GP implicit surface.

The same equations as teleop-shape (the paper's (1) and (2)): normalised thin-plate kernel,
spherical prior mean, contacts observed at 0 with noise sigma^2; dense posterior mean on the
grid (cdist + Cholesky), marching cubes at level 0, posterior variance at the mesh vertices.
It exists to be timed side by side with `teleop bench gp` (which runs it with `--reference`)
and to cross-check the Rust mesh on the same contacts.

Usage:
  gp_reference.py --contacts FILE.csv --prior-center X,Y,Z --prior-radius RHO \
      --bounds XMIN,YMIN,ZMIN,XMAX,YMAX,ZMAX --grid N [--kernel-radius R] [--noise-var S2] \
      [--repeat K]
Prints one JSON line: vertex and face counts and the median time of each stage (ms).
Needs: numpy, scipy, scikit-image (pip install numpy scipy scikit-image).
"""

import argparse
import json
import sys
import time

import numpy as np
from scipy.linalg import cho_factor, cho_solve, solve_triangular
from scipy.spatial.distance import cdist
from skimage.measure import marching_cubes


def floats(text, n):
    vals = [float(v) for v in text.split(",")]
    if len(vals) != n:
        raise SystemExit(f"expected {n} comma-separated numbers, got {text!r}")
    return np.array(vals)


def kernel(d, r):
    s = np.minimum(d / r, 1.0)
    return 2.0 * s**3 - 3.0 * s**2 + 1.0


def reconstruct(x, centre, rho, lo, hi, n, r, s2):
    times = {}
    t0 = time.perf_counter()
    k = kernel(cdist(x, x), r) + s2 * np.eye(len(x))
    factor = cho_factor(k, lower=True)
    resid = 0.0 - (np.linalg.norm(x - centre, axis=1) - rho)
    alpha = cho_solve(factor, resid)
    t1 = time.perf_counter()
    axes = [np.linspace(lo[a], hi[a], n) for a in range(3)]
    pts = np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, 3)
    mu = np.empty(len(pts))
    step = 32768  # chunks keep the cdist matrix in memory
    for i in range(0, len(pts), step):
        p = pts[i : i + step]
        mu[i : i + step] = np.linalg.norm(p - centre, axis=1) - rho + kernel(cdist(p, x), r) @ alpha
    t2 = time.perf_counter()
    spacing = tuple((hi - lo) / (n - 1))
    verts, faces, _, _ = marching_cubes(mu.reshape(n, n, n), 0.0, spacing=spacing)
    verts = verts + lo
    t3 = time.perf_counter()
    ks = kernel(cdist(x, verts), r)
    w = solve_triangular(factor[0], ks, lower=True)
    var = 1.0 - np.sum(w * w, axis=0)
    t4 = time.perf_counter()
    times = {
        "solve_ms": (t1 - t0) * 1e3,
        "grid_ms": (t2 - t1) * 1e3,
        "mesh_ms": (t3 - t2) * 1e3,
        "variance_ms": (t4 - t3) * 1e3,
        "total_ms": (t4 - t0) * 1e3,
    }
    return verts, faces, var, times


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--contacts", required=True)
    ap.add_argument("--prior-center", required=True)
    ap.add_argument("--prior-radius", type=float, required=True)
    ap.add_argument("--bounds", required=True)
    ap.add_argument("--grid", type=int, required=True)
    ap.add_argument("--kernel-radius", type=float)
    ap.add_argument("--noise-var", type=float, default=1e-4)
    ap.add_argument("--repeat", type=int, default=1)
    a = ap.parse_args()
    x = np.loadtxt(a.contacts, delimiter=",", ndmin=2, comments="#")
    centre = floats(a.prior_center, 3)
    b = floats(a.bounds, 6)
    lo, hi = b[:3], b[3:]
    r = a.kernel_radius if a.kernel_radius else float(np.linalg.norm(hi - lo))
    runs = []
    for _ in range(max(1, a.repeat)):
        verts, faces, var, times = reconstruct(x, centre, a.prior_radius, lo, hi, a.grid, r, a.noise_var)
        runs.append(times)
    med = {k: float(np.median([t[k] for t in runs])) for k in runs[0]}
    out = {"contacts": int(len(x)), "grid": a.grid, "vertices": int(len(verts)), "faces": int(len(faces))}
    out.update(med)
    out["variance_min"] = float(var.min())
    out["variance_max"] = float(var.max())
    print(json.dumps(out))
    return 0


if __name__ == "__main__":
    sys.exit(main())
