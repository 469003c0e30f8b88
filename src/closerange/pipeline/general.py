"""The general (DLT) bundle of a project with datum ``"inner-15"``, in the fields of a metric result."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..bundle.metric import CAMERA_PARAMETERS
from ..orient.dlt import decompose

__all__ = ["ProjectiveResult", "dlt_parameters"]


def dlt_parameters(R, centers, cameras):
    """(m, 11) DLT parameters of metric images: ``P = K R^T [I | -C]`` scaled to ``P_34 = 1``, with
    ``K = [[f / (1 + b1), -b2 f / (1 + b1), -x0], [0, f, -y0], [0, 0, -1]]`` (from ``X - C = lambda R (a, -f)``,
    ``a = [[1 + b1, b2], [0, 1]] (x - x0, y - y0)``, docs/CONVENTIONS.md); radial and decentring distortion are left out."""
    def K(c):
        b1, b2 = (0.0, 0.0) if c.distortion is None else (c.distortion.b1, c.distortion.b2)
        return [[c.f / (1 + b1), -b2 * c.f / (1 + b1), -c.x0], [0.0, c.f, -c.y0], [0.0, 0.0, -1.0]]

    K = np.array([K(c) for c in cameras])
    Rt = np.swapaxes(R, -1, -2)
    P = K @ np.concatenate([Rt, -(Rt @ centers[..., None])], axis=-1)
    return (P / P[:, 2:3, 3:4]).reshape(len(P), 12)[:, :11]


@dataclass
class ProjectiveResult:
    """The general (DLT) bundle of a project with datum ``"inner-15"``, in the fields of a metric result.

    ``L`` (m, 11) the DLT parameters; ``R``, ``centers`` and ``cameras`` (m, 10) (f, x0, y0, b1, b2 per
    image, no distortion) their decomposition (Okamoto eq. 1 / closerange.orient.dlt.decompose);
    ``eo_cov`` (m, 6, 6) of (Xs, Ys, Zs, theta) and ``camera_cov`` propagated from the covariance of
    ``L`` through the decomposition (central differences); ``points``, ``point_cov``, ``residuals`` and
    ``adjustment`` (closerange.bundle.solver.BundleResult) as the solver gives them.
    """

    L: np.ndarray
    R: np.ndarray
    centers: np.ndarray
    cameras: np.ndarray
    free: np.ndarray
    eo_cov: np.ndarray
    camera_cov: np.ndarray
    points: np.ndarray
    point_cov: np.ndarray
    residuals: np.ndarray
    sigma0: float
    redundancy: int
    adjustment: object

    @classmethod
    def of(cls, adjustment):
        L = adjustment.cameras
        m = len(L)
        h = 1e-7 * np.maximum(np.abs(L), 1e-12)  # (m, 11)
        steps = np.concatenate([np.eye(11), -np.eye(11)])[None] * h[:, None, :]  # (m, 22, 11)
        d = decompose(np.concatenate([L[:, None], L[:, None] + steps], axis=1))  # (m, 23)

        def values(d):
            small = d.R[:, 1:] @ np.swapaxes(d.R[:, :1], -1, -2)  # exp([theta]x) ~ R' R^T
            theta = np.stack([small[..., 2, 1] - small[..., 1, 2], small[..., 0, 2] - small[..., 2, 0],
                              small[..., 1, 0] - small[..., 0, 1]], axis=-1) / 2
            interior = np.stack([d.f, d.x0, d.y0, d.b1, d.b2], axis=-1)[:, 1:]
            return np.concatenate([d.center[:, 1:], theta, interior], axis=-1)  # (m, 22, 11)

        v = values(d)
        J = np.swapaxes((v[:, :11] - v[:, 11:]) / (2 * h[:, :, None]), -1, -2)  # (m, 11 outputs, 11 L)
        P = 11 * np.arange(m)[:, None] + np.arange(11)
        cov_L = adjustment.camera_cov[P[:, :, None], P[:, None, :]]  # (m, 11, 11)
        cov = J @ cov_L @ np.swapaxes(J, -1, -2)
        interior = [CAMERA_PARAMETERS.index(p) for p in ("f", "x0", "y0", "b1", "b2")]
        cameras = np.zeros((m, len(CAMERA_PARAMETERS)))
        cameras[:, interior] = np.stack([d.f, d.x0, d.y0, d.b1, d.b2], axis=-1)[:, 0]
        free = np.zeros(cameras.shape, bool)
        free[:, interior] = True
        camera_cov = np.zeros((m, len(CAMERA_PARAMETERS), len(CAMERA_PARAMETERS)))
        camera_cov[:, np.array(interior)[:, None], np.array(interior)[None, :]] = cov[:, 6:, 6:]
        return cls(L=L, R=d.R[:, 0], centers=d.center[:, 0], cameras=cameras, free=free, eo_cov=cov[:, :6, :6],
                   camera_cov=camera_cov, points=adjustment.points, point_cov=adjustment.point_cov,
                   residuals=adjustment.residuals, sigma0=adjustment.sigma0, redundancy=adjustment.redundancy,
                   adjustment=adjustment)

    def summary(self):
        return self.adjustment.summary()
