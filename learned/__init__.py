"""learned: the torch side of planegeom (NOPE-SAC pose head, plane matcher, checkpoints, refiners).

* ``PoseHead``: AIM, the one-plane pose hypotheses (G, E_r, E_t, D_r, D_t), hypothesis scoring and the
  four fusions (paper Sec. 4), batched over pairs on their valid rows only;
* ``PlaneMatcher``: attentional GNN descriptors, S = S_e + S_g, Sinkhorn with a learnable dustbin,
  mutual matches (paper Sec. 3.2);
* ``NopeSAC``: both, wired as the official inference (AIM -> matcher -> refinement -> post-filter);
* ``load_official_state_dict`` / ``load_weights`` / ``save_weights``: official and our weights,
  read without unpickling arbitrary objects;
* ``learned.refiners``: the ``nopesac-*`` refiners (registered through the ``planegeom.refiners``
  entry-point group).

Conventions: the heads work as the official code does, with poses (t, q) of camera 1 in camera 2's
Habitat frame and planes n*d in each view's OpenCV frame (``learned.geometry``); refiners convert
from the toolkit's OpenCV ``PairProblem`` with ``planegeom.adapters``. Installed with the
``learned`` extra (torch==2.13.0, CPU). Nothing here is imported by ``planegeom``.
"""

from .checkpoint import (
    FORMAT,
    SHIPPED_WEIGHTS,
    OfficialLoad,
    load_official_state_dict,
    load_weights,
    official_state_dict,
    read_weights,
    save_weights,
)
from .matcher import MatcherOutput, PlaneMatcher, log_sinkhorn, mutual_assignment
from .model import NopeSAC, NopeSACOutput, matched_pairs
from .pose_head import FUSIONS, NUM_QUERIES, AimOutput, PoseHead, PoseHeadOutput

__all__ = [
    "FUSIONS",
    "NUM_QUERIES",
    "FORMAT",
    "SHIPPED_WEIGHTS",
    "AimOutput",
    "PoseHead",
    "PoseHeadOutput",
    "MatcherOutput",
    "PlaneMatcher",
    "log_sinkhorn",
    "mutual_assignment",
    "NopeSAC",
    "NopeSACOutput",
    "matched_pairs",
    "OfficialLoad",
    "load_official_state_dict",
    "official_state_dict",
    "read_weights",
    "load_weights",
    "save_weights",
]
