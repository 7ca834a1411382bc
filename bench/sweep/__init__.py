"""``planegeom sweep``: refiners over a grid of plane noise, outlier ratio, number of matches and refiner
options on random plane pairs, with every cell cached on disk by the hash of its inputs and code version
(a killed sweep resumes; a changed refiner recomputes only its cells), run serially, on local processes
(joblib) or on a Dask distributed cluster, with the same bytes out in every case."""

from .grid import CellSpec, GridPoint, SweepConfig, expand, parse_option
from .run import SweepRun, run_sweep

__all__ = ["CellSpec", "GridPoint", "SweepConfig", "SweepRun", "expand", "parse_option", "run_sweep"]
