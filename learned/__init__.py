"""learned: the torch side of planegeom (NOPE-SAC pose head, plane matcher, losses, training, checkpoints).

Installed with the ``learned`` extra (torch==2.13.0, CPU). Nothing here is imported by ``planegeom``;
its refiners register through the ``planegeom.refiners`` entry-point group.
"""
