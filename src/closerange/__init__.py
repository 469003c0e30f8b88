"""closerange: rigorous analytical photogrammetry with big rotation angles."""
from . import rotation
from .camera import Brown, Camera
from .exceptions import CloserangeError, DatumDefectError, DegenerateGeometryError, InputError

__all__ = [
    "rotation",
    "Camera",
    "Brown",
    "CloserangeError",
    "InputError",
    "DegenerateGeometryError",
    "DatumDefectError",
]
