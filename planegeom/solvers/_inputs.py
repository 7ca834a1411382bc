"""Argument checks shared by the plane-correspondence solvers."""

from __future__ import annotations

import numpy as np

from .. import validate


def solver_inputs(valid, weights, rank_tol, *, R0=False, t0=False, **planes):
    """Validate and broadcast a solver's inputs to one batch shape.

    planes: the named correspondence arrays (``n1``, ``d1``, ``n2``, ``d2``); weights, valid: (..., M);
    R0, t0: the prior (None for the default identity / zero; False when the solver takes none).
    Returns (planes, w, R0, t0, tol) with padding rows weighted 0; R0 / t0 are None when not taken.
    """
    planes, v = validate.correspondences(valid, **planes)
    w = np.ones(v.shape) if weights is None else validate.weights(weights, "weights", v.shape)
    w = np.where(v, w, 0.0)
    cores = {"w": (w, 1)}
    if R0 is not False:
        R0 = np.eye(3) if R0 is None else validate.rotations(R0, "R0")
        cores["R0"] = (R0, 2)
    if t0 is not False:
        t0 = np.zeros(3) if t0 is None else validate.as_float(t0, "t0", trailing=(3,))
        cores["t0"] = (t0, 1)
    lead = validate.lead_shape(**cores)
    tol = validate.finite_scalar(rank_tol, "rank_tol", positive_only=True)
    M = v.shape[-1]
    planes = {k: np.broadcast_to(x, lead + x.shape[-2 if k.startswith("n") else -1:]) for k, x in planes.items()}
    return (planes, np.broadcast_to(w, lead + (M,)),
            None if R0 is False else np.broadcast_to(R0, lead + (3, 3)),
            None if t0 is False else np.broadcast_to(t0, lead + (3,)), tol)
