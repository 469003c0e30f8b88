"""The result of the metric bundle (:func:`closerange.bundle.metric.metric_bundle`): :class:`MetricResult`,
its covariances and its change of datum (S-transformation)."""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

import numpy as np

from .. import rotation as rotation_module
from ..exceptions import InputError
from . import datum as datum_module
from .auxiliary import Distances, ExteriorPriors
from .metric_model import CAMERA_PARAMETERS, camera_from_vector, parameter_columns
from .solver import BundleResult

__all__ = ["MetricResult"]

# --------------------------------------------------------------------------
# the result
# --------------------------------------------------------------------------
@dataclass
class MetricResult:
    """Result of :func:`metric_bundle` (batch dimensions ``...``).

    Fields
    ------
    R : (..., m, 3, 3)
        Image -> object rotations.
    centers : (..., m, 3)
        Perspective centres.
    cameras : (..., c, 10)
        Interior orientations (:data:`CAMERA_PARAMETERS`); :meth:`camera` gives one as a Camera.
    points : (..., n, 3)
        Object points (check points: as intersected, ``check_points``).
    parameter_names : tuple
        The outer unknowns: ``(Xs, Ys, Zs, theta_X, theta_Y, theta_Z)`` per image, then the
        free camera parameters.
    cov : (..., P, P)
        A posteriori covariance ``sigma0^2 Q`` of the outer unknowns (``cofactor``: Q).
    eo_cov : (..., m, 6, 6)
        Of ``(Xs, Ys, Zs, theta)`` per image (m, rad).
    camera_cov : (..., c, 10, 10)
        Of the interior orientation (zero rows for fixed parameters).
    image_cameras : (..., m, 10)
        The interior orientation of each image: its camera's, with the image's own values of the
        image-variant parameters (``variant``); ``cameras`` holds for those the mean over the camera's
        images (and ``camera_cov`` the covariance of that mean).
    image_camera_cov : (..., m, 10, 10)
        Of each image's interior orientation.
    point_cov : (..., n, 3, 3)
    sigma0, redundancy, residuals (..., k, 2)
        ``residuals``: of the observations that took part (``observation_index``).
    priors : closerange.bundle.auxiliary.ExteriorPriors or None
        The observed exterior orientation; its residuals are the adjustment's ``outer_residuals`` (the centres,
        then the angles, one row per prior image each).
    distances : closerange.bundle.auxiliary.Distances or None
        The observed distances; their residuals (adjusted - observed) are the last rows of ``outer_residuals``
        (first component).
    check_ids : (h,) ; check_points (..., h, 3) ; check_differences (..., h, 3)
        Check points: intersected from the adjusted images, minus the given coordinates.
    observation_index : (k,)
        Which of the network's observations took part (check points held out).
    adjustment : closerange.bundle.solver.BundleResult
        The solver's result (statistics, iterations, summary).
    """

    R: np.ndarray
    centers: np.ndarray
    cameras: np.ndarray
    points: np.ndarray
    parameter_names: tuple
    cov: np.ndarray
    cofactor: np.ndarray
    eo_cov: np.ndarray
    camera_cov: np.ndarray
    point_cov: np.ndarray
    sigma0: np.ndarray
    redundancy: np.ndarray
    residuals: np.ndarray
    check_ids: np.ndarray
    check_points: np.ndarray
    check_differences: np.ndarray
    observation_index: np.ndarray
    free: np.ndarray
    variant: np.ndarray
    image_camera: np.ndarray
    image_cameras: np.ndarray
    image_camera_cov: np.ndarray
    converged: np.ndarray
    iterations: np.ndarray
    termination: np.ndarray
    adjustment: BundleResult = field(repr=False)
    camera_labels: tuple | None = None
    priors: ExteriorPriors | None = None
    distances: Distances | None = None

    @property
    def termination_type(self):
        """Why the solver stopped (:class:`closerange.lsq.Termination`; ``termination`` says it in words)."""
        return self.adjustment.termination_type

    def camera(self, j=0):
        """Camera ``j`` as a :class:`closerange.Camera` (a single problem)."""
        if np.ndim(self.sigma0):
            raise InputError("camera() takes the result of a single problem, not a batch")
        return camera_from_vector(self.cameras[j])

    def angles(self, convention="phi-omega-kappa", degrees=False):
        """(..., m, 3) rotation angles, see :mod:`closerange.rotation`."""
        return rotation_module.to_angles(self.R, convention, degrees)

    def correlations(self):
        """Correlation matrix (..., P, P) of the outer unknowns."""
        s = np.sqrt(np.diagonal(self.cov, axis1=-2, axis2=-1))
        with np.errstate(invalid="ignore", divide="ignore"):
            return self.cov / (s[..., :, None] * s[..., None, :])

    def change_datum(self, reference=None, datum_points=None):
        """This result in another datum: the inner constraints of a similarity over ``datum_points`` (S-transformation).

        The new datum is the inner-constraint datum of a 7-parameter similarity
        over ``datum_points`` with respect to ``reference``
        (:func:`closerange.bundle.datum.similarity_change`, which also
        :func:`closerange.bundle.datum.change_datum` uses for points alone):
        the images and points are moved by the similarity that fits the datum
        points onto the reference (exactly, not linearised), and the whole
        cofactor matrix of the outer unknowns and the points becomes ``S M Q
        M^T S^T`` (``M``: centres and points ``s Rot``, rotation increments
        ``Rot``, interior orientation unchanged). With the default reference,
        the result's own points, nothing moves and only the precision
        changes: the cofactors become those of the inner datum (least trace of
        the datum points' covariance), e.g. from minimal constraints.

        Transformed: ``R``, ``centers``, ``points``, ``check_points``,
        ``cov``/``cofactor``, ``eo_cov``, ``point_cov`` and the adjustment's
        state, points and cofactors (``camera_cofactor``, ``point_cofactor``,
        ``point_cofactor_full``, ``camera_point_cofactor``). Unchanged, because
        a change of datum does not change them: the interior orientation and
        ``camera_cov`` (a similarity does not act on it), ``sigma0``,
        redundancy, residuals and the cofactors of the adjusted observations
        (``computed_cofactor``, redundancy numbers, w-tests). Nothing is
        adjusted again; ``check_differences`` are kept as computed in the
        adjustment's datum, against the given coordinates (in the new datum
        they would measure the change of datum, not the check points). With an
        over-determined control datum (weighted or more than 7 fixed
        coordinates) the new solution is the S-transformed estimate, not an
        adjustment: its control residuals are those of the original.

        Parameters
        ----------
        reference : array_like, shape (..., n, 3), optional
            The coordinates the new datum refers to (default ``points``).
        datum_points : sequence of int, optional
            The points of the new datum (default all but the check points).

        Returns
        -------
        MetricResult

        Raises
        ------
        InputError
            A result without the full cofactor matrix (adjust with
            ``Options(full_point_covariance=True)``), a wrong reference shape,
            datum points that are check points or do not fix a similarity.

        References
        ----------
        W. Baarda (1973), S-transformations and criterion matrices.

        Examples
        --------
        Minimal constraints (7 fixed coordinates) carried into the inner
        datum: the fixed points get a covariance, the trace gets smaller.

        >>> from closerange import Camera
        >>> from closerange.bundle.metric import Control, MetricNetwork, Observations, metric_bundle
        >>> from closerange.rotation import from_angles
        >>> rng = np.random.default_rng(0)
        >>> XYZ = rng.uniform(-5, 5, (12, 3))
        >>> R = from_angles(*np.radians([[0, 0, 0], [30, 0, 90], [0, -30, 180], [-30, 0, 270]]).T)
        >>> centers = np.array([[0, 0, 30.0], [15, 0, 26], [0, 15, 26], [-15, 0, 26]])
        >>> xy = Camera(50.0).project(R, centers, XYZ) + rng.normal(scale=0.002, size=(4, 12, 2))
        >>> obs = Observations(np.repeat(np.arange(4), 12), np.tile(np.arange(12), 4), xy.reshape(-1, 2), 0.002)
        >>> axes = [[1, 1, 1], [1, 1, 1], [0, 0, 1]]
        >>> network = MetricNetwork(obs, (0,) * 4, (Camera(50.0),), control=Control([0, 1, 2], XYZ[:3], axes=axes),
        ...                         datum="minimal")
        >>> minimal = metric_bundle(network, R, centers, XYZ, {"full_point_covariance": True})
        >>> inner = minimal.change_datum()
        >>> float(np.abs(inner.points - minimal.points).max()) < 1e-12, bool(inner.point_cov[0].trace() > 0)
        (True, True)
        >>> bool(np.trace(inner.point_cov, axis1=-2, axis2=-1).sum() < np.trace(minimal.point_cov, axis1=-2,
        ...                                                                     axis2=-1).sum())
        True
        """
        adj = self.adjustment
        if self.distances is not None:
            raise InputError("change_datum of a network with distances is not available: the ends of the distances "
                             "are among the outer unknowns (adjust in the datum wanted instead)")
        if adj.point_cofactor_full is None or adj.camera_point_cofactor is None:
            raise InputError("change_datum needs the whole cofactor matrix of cameras and points, which this result "
                             "does not have: adjust with Options(full_point_covariance=True)")
        n, m = self.points.shape[-2], self.R.shape[-3]
        active = np.ones(n, dtype=bool)
        active[self.check_ids] = False
        datum = datum_module.datum_mask(n, datum_points, active)
        reference = self.points if reference is None else np.asarray(reference, dtype=float)
        if reference.ndim < 2 or reference.shape[-2:] != (n, 3):
            raise InputError(f"reference must have shape (..., {n}, 3), got {reference.shape}")
        Q_cc, Q_cp = adj.camera_cofactor, adj.camera_point_cofactor
        P = Q_cc.shape[-1]
        joint = np.concatenate([np.concatenate([Q_cc, Q_cp], axis=-1),
                                np.concatenate([np.swapaxes(Q_cp, -1, -2), adj.point_cofactor_full], axis=-1)],
                               axis=-2)
        (scale, Rot, t), points, centers, Q = datum_module.similarity_change(
            self.points, reference, joint, datum, self.centers, active, P - 6 * m)
        R = Rot[..., None, :, :] @ self.R
        index = 3 * np.arange(n)[:, None] + np.arange(3)
        point_Q = Q[..., P + index[:, :, None], P + index[:, None, :]]
        images = np.concatenate([centers, R.reshape(R.shape[:-2] + (9,))], axis=-1)
        name = datum_module.similarity(points=datum_points).name
        adjustment = dataclasses.replace(
            adj, cameras=images, state=(images,) + tuple(adj.state[1:]),
            points=t[..., None, :] + scale[..., None, None] * adj.points @ np.swapaxes(Rot, -1, -2),
            camera_cofactor=Q[..., :P, :P], point_cofactor=point_Q, point_cofactor_full=Q[..., P:, P:],
            camera_point_cofactor=Q[..., :P, P:], datum=f"{name}, S-transformed from {adj.datum}")
        cov, eo, camera_cov, image_cov, point_cov = _covariances(Q[..., :P, :P], point_Q, self.sigma0,
                                                                 self.image_camera, self.free, self.variant,
                                                                 self.check_ids)
        return dataclasses.replace(self, R=R, centers=centers, points=points, cov=cov, cofactor=Q[..., :P, :P],
                                   eo_cov=eo, camera_cov=camera_cov, image_camera_cov=image_cov, point_cov=point_cov,
                                   check_points=points[..., self.check_ids, :], adjustment=adjustment)

    @property
    def check_rmse(self):
        """(..., 3) RMS of the check point differences per axis."""
        return np.sqrt(np.mean(self.check_differences**2, axis=-2))

    def statistics(self):
        """The figures as a JSON-serialisable dict: the solver's, plus cameras and check points."""
        s = self.adjustment.statistics()
        if np.ndim(self.sigma0) == 0:
            std = np.sqrt(np.clip(np.diagonal(self.camera_cov, axis1=-2, axis2=-1), 0.0, None))
            s["interior_orientation"] = [
                {name: {"value": float(self.cameras[j, p]), "std": float(std[j, p]) if self.free[j, p] else None}
                 for p, name in enumerate(CAMERA_PARAMETERS)} for j in range(len(self.cameras))]
            s["check_points"] = [{"id": int(i), "dX": d[0], "dY": d[1], "dZ": d[2]}
                                 for i, d in zip(self.check_ids, self.check_differences.tolist())]
            s["check_rmse"] = self.check_rmse.tolist() if len(self.check_ids) else None
        return s

    def summary(self):
        """The solver's report, then the interior orientation (value +- std) and the check points."""
        lines = [self.adjustment.summary()]
        if np.ndim(self.sigma0) == 0:
            std = np.sqrt(np.clip(np.diagonal(self.camera_cov, axis1=-2, axis2=-1), 0.0, None))
            lines += ["", "  interior orientation (value +- a posteriori std; fixed: no std)"]
            for j in range(len(self.cameras)):
                parts = [f"{name} {self.cameras[j, p]:.6g}" + (f" +- {std[j, p]:.2g}" if self.free[j, p] else "")
                         + (" (mean of its images' values)" if self.variant[j, p] else "")
                         for p, name in enumerate(CAMERA_PARAMETERS) if self.free[j, p] or self.cameras[j, p] != 0]
                name = self.camera_labels[j] if self.camera_labels is not None else j
                lines.append(f"    camera {name}: " + ", ".join(parts))
            if self.variant.any():
                lines.append(f"  image-variant parameters: {self.image_cameras.shape[-2]} images' own values in "
                             "image_cameras, their covariances in image_camera_cov")
            if len(self.check_ids):
                rmse = self.check_rmse
                lines.append(f"  check points: {len(self.check_ids)}, RMS of computed - given "
                             f"X {rmse[0]:.4g}, Y {rmse[1]:.4g}, Z {rmse[2]:.4g}")
        return "\n".join(lines)


def _covariances(cofactor, point_cofactor, sigma0, image_camera, free, variant, check_ids):
    """A posteriori covariances from the cofactors: ``cov`` (..., P, P), ``eo_cov`` (..., m, 6, 6),
    ``camera_cov`` (..., c, 10, 10) (zero for fixed parameters; of the mean over the camera's images for an
    image-variant one), ``image_camera_cov`` (..., m, 10, 10) and ``point_cov`` (..., n, 3, 3) (NaN for check
    points)."""
    variance = np.asarray(sigma0, dtype=float)[..., None, None] ** 2
    cov = variance * cofactor
    P, m, c = cov.shape[-1], len(image_camera), len(free)
    eo = 6 * np.arange(m)[:, None] + np.arange(6)
    _, column = parameter_columns(image_camera, free & ~variant, variant)
    column = np.where(column >= 0, column - 6 * m, P - 6 * m)  # into the interior orientation block, padded
    padded = np.zeros(cov.shape[:-2] + (P - 6 * m + 1, P - 6 * m + 1))
    padded[..., :-1, :-1] = cov[..., 6 * m:, 6 * m:]
    image_cov = padded[..., column[:, :, None], column[:, None, :]]
    mean = np.zeros((c, len(CAMERA_PARAMETERS), P - 6 * m + 1))  # a camera's values: the mean of its images'
    count = np.bincount(image_camera, minlength=c)
    np.add.at(mean, (image_camera[:, None], np.arange(len(CAMERA_PARAMETERS)), column),
              1.0 / count[image_camera][:, None])
    mean[..., -1] = 0.0
    camera_cov = np.einsum("cpi,...ij,cqj->...cpq", mean, padded, mean)
    point_cov = variance[..., None] * point_cofactor
    point_cov[..., check_ids, :, :] = np.nan
    return cov, cov[..., eo[:, :, None], eo[:, None, :]], camera_cov, image_cov, point_cov
