"""closerange: rigorous analytical photogrammetry with big rotation angles.

Orientation without approximate values for any rotation (Lu Jue), with the
nine rotation-matrix elements as unknowns and orthogonality conditions, on one
least-squares engine (:mod:`closerange.lsq`).
"""
from . import rotation
from .camera import Brown, Camera
from .exceptions import CloserangeError, DatumDefectError, DegenerateGeometryError, InputError
from .orient.absolute import Similarity, absolute_orientation
from .orient.dlt import DLT, dlt
from .orient.intersection import Point, intersect
from .orient.relative import RelativeOrientation, relative_orientation
from .orient.resection import Orientation, resection

__all__ = [
    "rotation",
    "Camera",
    "Brown",
    "resection",
    "Orientation",
    "relative_orientation",
    "RelativeOrientation",
    "intersect",
    "Point",
    "absolute_orientation",
    "Similarity",
    "dlt",
    "DLT",
    "CloserangeError",
    "InputError",
    "DegenerateGeometryError",
    "DatumDefectError",
]
