"""The project's errors: one small hierarchy (DESIGN.md, "Errors and bad input").

A user's mistake raises one of these with one clear sentence that names the
argument, file, line, image or point at fault. Non-convergence is never an
exception: it is reported in the result (``converged``, ``termination``).
"""


class CloserangeError(Exception):
    """Base of every error closerange raises on purpose."""


class InputError(CloserangeError, ValueError):
    """Bad files or arguments: wrong shape, NaN, too few points, duplicate ids."""


class DegenerateGeometryError(CloserangeError):
    """The geometry cannot determine the unknowns: collinear or coplanar
    points where they must not be, points behind the camera, no valid solution."""


class DatumDefectError(CloserangeError):
    """The normal equations are singular; the message names the parameters
    that are not determined."""
