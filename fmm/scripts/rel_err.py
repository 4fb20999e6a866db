#!/usr/bin/env python3
"""Relative L2 error of a velocity file against an exact numpy direct sum on K random targets,
in leuko's normalisation (same check as ../shared/peers/fmm3d_peer.py, same seed => same targets).

  rel_err.py SOURCES.npy U.npy [--stokeslet F.npy] [--stresslet Q.npy --normals N.npy] [--check 200]
"""
import argparse, json
import numpy as np
ap = argparse.ArgumentParser()
ap.add_argument("sources"); ap.add_argument("u")
ap.add_argument("--stokeslet"); ap.add_argument("--stresslet"); ap.add_argument("--normals")
ap.add_argument("--check", type=int, default=200); ap.add_argument("--seed", type=int, default=0)
a = ap.parse_args()
X = np.load(a.sources); U = np.load(a.u)
F = np.load(a.stokeslet) if a.stokeslet else None
Q = np.load(a.stresslet) if a.stresslet else None
N = np.load(a.normals) if a.normals else None
idx = np.random.default_rng(a.seed).choice(len(X), min(a.check, len(X)), replace=False)
r = X[idx][:, None, :] - X[None, :, :]
r2 = np.einsum("mcj,mcj->mc", r, r)
with np.errstate(divide="ignore"):
    ri = np.where(r2 > 0, 1 / np.sqrt(r2), 0.0)
u = np.zeros((len(idx), 3))
if F is not None:
    rf = np.einsum("mcj,cj->mc", r, F)
    u += (ri @ F + np.einsum("mc,mcj->mj", rf * ri**3, r)) / (8 * np.pi)
if Q is not None:
    rq = np.einsum("mcj,cj->mc", r, Q); rn = np.einsum("mcj,cj->mc", r, N)
    u += np.einsum("mc,mcj->mj", -(3 / (4 * np.pi)) * rq * rn * ri**5, r)
print(json.dumps({"rel_err": float(np.linalg.norm(U[idx] - u) / np.linalg.norm(u))}))
