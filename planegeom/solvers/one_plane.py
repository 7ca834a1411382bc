"""The analytic one-plane pose hypothesis: the geometric counterpart of NOPE-SAC's learned one-plane pose."""

from __future__ import annotations

from .. import validate
from .. import _kernels as kern

__all__ = ["one_plane_hypothesis"]


def one_plane_hypothesis(R0, t0, n1, d1, n2, d2):
    """Pose that satisfies one plane correspondence exactly while staying closest to an initial pose.

    R0: (..., 3, 3), t0: (..., 3), the initial pose ``cam2_from_cam1``; n1, n2: (..., 3) unit
    normals and d1, d2: (...) positive offsets (metres) of one correspondence. Leading shapes
    broadcast: for M hypotheses of one pair pass ``R0[..., None, :, :]``, ``t0[..., None, :]`` and
    planes of shape (..., M, 3) / (..., M).

    Rotation: the smallest rotation change that takes ``R0 n1`` onto ``n2`` (about ``R0 n1 x n2``),
    applied after R0. Translation: t0 moved along n2 so that the warped offset matches,
    ``d1 + n2 . t = d2``. A plane fixes one normal direction (two rotation degrees of freedom) and one
    translation component; the other three degrees of freedom keep their initial values.
    Returns (R (..., 3, 3), t (..., 3)).
    """
    R0 = validate.rotations(R0, "R0")
    t0 = validate.as_float(t0, "t0", trailing=(3,))
    n1 = validate.unit_vectors(n1, "n1")
    n2 = validate.unit_vectors(n2, "n2")
    d1 = validate.positive(d1, "d1")
    d2 = validate.positive(d2, "d2")
    lead = validate.lead_shape(R0=(R0, 2), t0=(t0, 1), n1=(n1, 1), n2=(n2, 1), d1=(d1, 0), d2=(d2, 0))
    vec = lambda x: kern.vec_in(kern.flat(x, lead, (3,)))
    R, t = kern.one_plane(kern.mat_in(kern.flat(R0, lead, (3, 3))), vec(t0), vec(n1),
                          kern.flat(d1, lead, ()), vec(n2), kern.flat(d2, lead, ()))
    return kern.mat_out(R).reshape(lead + (3, 3)), kern.vec_out(t).reshape(lead + (3,))
