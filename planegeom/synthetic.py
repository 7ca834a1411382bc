"""Deprecated alias of ``planegeom.synth`` (the synthetic benchmark moved there); goes in the next release."""

import warnings as _warnings

from .synth import *  # noqa: F401,F403
from .synth import __all__  # noqa: F401

_warnings.warn("planegeom.synthetic is now planegeom.synth; the old name goes in the next release",
               DeprecationWarning, stacklevel=2)
