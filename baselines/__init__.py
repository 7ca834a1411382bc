"""baselines: reimplemented competitors (SparsePlanes discrete and continuous, keypoint 5-point, PlaneFormers).

Each registers as a refiner through the ``planegeom.refiners`` entry-point group.
"""
