"""Pair files for the side-by-side runner: synthetic sets, plane observations and SparsePlanes JSON.

``load_cases(path, pairs)`` reads the first ``pairs`` pairs of any of the three formats as
``bench.compare.Case``s (the ``PairProblem``, the ground-truth ``cam2_from_cam1`` and a note on how the
problem was made), with the set's family ("mp3d", "scannet") when the file is a synthetic set. The benchmark measures errors
against the ground truth, so pairs without a ground-truth pose are left out (and counted in the
note); a pair without an initial pose starts from the identity, and the note says so.
"""

from __future__ import annotations

import planegeom as pg
import planegeom.io as pio

__all__ = ["load_cases"]


def load_cases(path, pairs: int):
    """(cases, family): the first ``pairs`` pairs of ``path`` that have a ground-truth pose (ValueError
    when none has); family is the synthetic set's, else None."""
    from .compare import Case

    fmt = pio.file_format(path)
    import planegeom.synth as synth

    if fmt == synth.FORMAT:
        data = synth.load_dataset(path)
        return [Case(it.problem, it.gt.pose) for it in data[:pairs]], data.family
    observed = pio.load_pairs(path)
    labelled = [p for p in observed if p.truth is not None]
    if not labelled:
        raise ValueError(f"data: none of the {len(observed)} pairs of {path} has a ground-truth pose; "
                         "compare measures errors against it")
    labelled = labelled[:pairs]
    notes = []
    dropped = len(observed) - sum(p.truth is not None for p in observed)
    if dropped:
        notes.append(f"{dropped} of {len(observed)} pairs have no ground-truth pose and are left out")
    no_initial = sum(p.initial is None for p in labelled)
    if no_initial:
        notes.append(f"{no_initial} of {len(labelled)} pairs have no initial pose and start from the identity")
    if fmt == pio.SPARSEPLANES_JSON:
        notes.append("planes and candidate matches are the annotations' (oracle matching), K the Matterport3D one")
    note = "; ".join(notes)
    return [Case(p.problem(p.initial if p.initial is not None else pg.Pose.identity()), p.truth.pose, note)
            for p in labelled], None
