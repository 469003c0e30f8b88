"""The orientation of a whole network of images without approximate values (:func:`orient_network`).

Closed forms first (resection on control points, the given approximations, Lu Jue's strip chain, the
relative orientation of the best pair), then intersection and resection alternately; the checks of a
mirrored network. See :func:`orient_network` for the order and the thresholds below.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..camera import Camera
from ..exceptions import CloserangeError, DegenerateGeometryError, InputError
from ..orient.absolute import absolute_orientation
from ..orient.dlt import dlt
from ..orient.intersection import intersect_rays
from ..orient.minimal import umeyama
from ..orient.planar import MIN_VIEWS_PRINCIPAL_POINT, planar_interior_orientation
from ..orient.relative import relative_orientation
from ..orient.resection import resection
from .chain import ImagePoints, analytical_chain

__all__ = ["NetworkOrientation", "orient_network", "MIN_CONTROL_RESECTION", "MIN_TIE_RESECTION", "MIN_RELATIVE",
           "CORRUPT_SIGMA0", "FIT_SIGMA0", "DLT_GAIN", "MIN_RAY_ANGLE", "PARALLEL_RAYS"]

#: least number of control points for a resection (Lu Jue section 2 needs 4, see orient.resection)
MIN_CONTROL_RESECTION = 4
#: least number of intersected points for a later resection (redundancy for a check of the fit)
MIN_TIE_RESECTION = 6
#: least number of points common to a pair for relative orientation (orient.relative)
MIN_RELATIVE = 8
#: an image whose resection has sigma0 above this (a posteriori / a priori) does not follow a central
#: projection of its points: its measurements are refused as corrupted
CORRUPT_SIGMA0 = 100.0
#: the fit test of a start: a resection with the given camera (or a given approximate orientation) whose
#: sigma0 exceeds this does not fit; the DLT is tried where it can be and the better fit is kept
FIT_SIGMA0 = 10.0
#: the DLT replaces a resection that failed its fit test only when it fits this many times better (sigma0)
DLT_GAIN = 2.0
#: the least relief (smallest over largest singular value of the centred points) of an object on which the DLT is
#: tried: on a nearly flat one its interior orientation rests on the relief alone (DBAT's camcal sheet, about
#: 0.3 %, measured from its photographs: the DLT's f 4.35 mm, the camera's 7.47, fitted better than the
#: resection with the nominal camera only through the lens distortion); Zhang's planar start serves flat objects
DLT_RELIEF = 0.02
#: points whose relief is below this are coplanar (the handedness test, Zhang's planar start)
COPLANAR = 1e-3
#: rays of one point that meet at less than this angle (rad) are narrow: the point gets its linear
#: intersection as a start and takes part in the bundle, but is not used to resect further images
MIN_RAY_ANGLE = np.radians(1.0)
#: rays closer to parallel than this (rad) give no intersection at all
PARALLEL_RAYS = 1e-6


@dataclass
class NetworkOrientation:
    """Approximations of a whole network found without approximate values (:func:`orient_network`).

    ``R`` (m, 3, 3) image -> object rotations and ``centers`` (m, 3), NaN for
    images not oriented (``oriented`` (m,) bool); ``points`` (n, 3), NaN
    where a point could not be intersected; ``methods`` per oriented image
    ``{"image", "method", "detail"}`` in the order they were oriented;
    ``failed`` ``{"image", "reason"}``; ``left_out`` ``{"point", "reason"}``
    for the points that got no start value (by the user's id); ``narrow``
    the ids of points whose rays meet at less than :data:`MIN_RAY_ANGLE`
    (started, not used for resections); ``notes`` sentences on given
    approximations that were replaced; ``frame`` ``"object"`` (tied to the
    control points or to the given approximations) or ``"model"`` (no
    control: the first pair's model frame, base 1); ``cameras`` the camera of
    each image as used for its rays (the given one, the DLT's decomposition
    where the DLT oriented it, or the planar start's); ``planar``: image
    index -> how its interior orientation was started in closed form from
    views of planar control (Zhang 2000).
    """

    image_ids: tuple
    point_ids: tuple
    R: np.ndarray
    centers: np.ndarray
    points: np.ndarray
    oriented: np.ndarray
    methods: list
    failed: list
    frame: str
    cameras: list
    left_out: list
    narrow: tuple
    notes: list
    planar: dict = field(default_factory=dict)

    def summary(self):
        lines = [f"orientation without approximate values: {int(self.oriented.sum())} of {len(self.image_ids)} "
                 f"images, {int(np.isfinite(self.points[:, 0]).sum())} of {len(self.point_ids)} points "
                 f"({self.frame} frame)"]
        lines += [f"  {m['image']}: {m['method']}, {m['detail']}" for m in self.methods]
        lines += [f"  {f['image']}: NOT oriented: {f['reason']}" for f in self.failed]
        if self.narrow:
            lines.append(f"  {len(self.narrow)} point(s) with rays meeting at less than "
                         f"{np.degrees(MIN_RAY_ANGLE):g} deg: started by linear intersection, weighed by the bundle")
        reasons = {}
        for item in self.left_out:
            reasons.setdefault(item["reason"], []).append(item["point"])
        lines += [f"  {len(ids)} point(s) without a start value ({reason}): {_listed(ids)}"
                  for reason, ids in reasons.items()]
        return "\n".join(lines)


def _listed(ids, shown=10):
    ids = [str(i) for i in ids]
    return ", ".join(ids[:shown]) + (f" and {len(ids) - shown} more" if len(ids) > shown else "")


class _Network:
    """The growing state of :func:`orient_network` (one frame at a time)."""

    def __init__(self, image_points, cameras, sigma, control_index, control_xyz, uncalibrated, priors, options):
        self.ids, self.pids = image_points.image_ids, image_points.point_ids
        self.xy, self.observed = image_points.xy, image_points.observed
        m, n = self.observed.shape
        self.cams, self.sigma, self.options = cameras, sigma, options
        self.control_index, self.control_xyz = np.asarray(control_index, dtype=np.int64), control_xyz
        self.uncalibrated, self.priors = uncalibrated, priors
        self.R, self.C = np.full((m, 3, 3), np.nan), np.full((m, 3), np.nan)
        self.X = np.full((n, 3), np.nan)
        self.rays_done = np.zeros(n, np.int64)  # oriented rays of each point at its last intersection
        self.narrow = np.zeros(n, bool)
        self.why = {}  # point -> why it has no start value
        self.oriented = np.zeros(m, bool)
        self.failed, self.methods, self.frame, self.notes = {}, [], "object", []
        self._vectors = {}
        self.planar = {}
        self.control_fits = {}  # image -> (sigma0, redundancy) of its resection on control points

    @property
    def known(self):
        """Points usable for a resection: intersected at a usable angle, or control in the object frame."""
        return np.isfinite(self.X[:, 0]) & ~self.narrow

    def candidates(self):
        return [j for j in range(len(self.ids)) if not self.oriented[j] and j not in self.failed]

    def fail(self, j, reason):
        self.failed[j] = reason

    def accept(self, j, R, C, method, detail):
        self.R[j], self.C[j], self.oriented[j] = R, C, True
        self.methods.append({"image": str(self.ids[j]), "method": method, "detail": detail})
        return True

    def _fit(self, j, R, C, use):
        """sigma0 of image j's measurements of the points ``use`` against the orientation (R, C) (a priori 1)."""
        camera = self.cams[j]
        if not (np.einsum("ji,pj->pi", R, self.X[use] - C)[:, 2] < 0).all():
            return np.inf
        corrected = camera.image_vectors(self.xy[j, use])[:, :2] + (camera.x0, camera.y0)
        r = (corrected - camera.project(R, C, self.X[use])) / self.sigma[j, use]
        return float(np.sqrt(np.sum(r ** 2) / max(2 * use.sum() - 6, 1)))

    def resect(self, j, use, what):
        """Orient image j on the points ``use``: the given approximation if it fits, else the resection with the
        project's camera (its distortion applied), else (uncalibrated camera, resection failing the fit test)
        the DLT, whichever fits better."""
        xy, XYZ, sigma = self.xy[j, use], self.X[use], self.sigma[j, use]
        reason = _collinear(xy, "image") or _collinear(XYZ, "object")
        if reason:
            return self.fail(j, f"its {len(xy)} {what} are {reason}")
        tried, found = [], []
        if self.priors[j] is not None:
            s0 = self._fit(j, *self.priors[j], use)
            if s0 <= FIT_SIGMA0:
                return self.accept(j, *self.priors[j], "given approximation",
                                   f"from project.toml, checked on {len(xy)} {what} (sigma0 {s0:.3g})")
            tried.append(f"its approximate orientation in project.toml does not fit its {len(xy)} {what} "
                         f"(sigma0 {s0:.3g} > {FIT_SIGMA0:g}): replaced by the closed form")
        try:
            o = resection(xy, XYZ, self.cams[j], sigma=sigma, options=self.options)
            if o.converged:
                if what == "control points":  # for the handedness test
                    self.control_fits[j] = (float(o.sigma0), int(o.adjustment.redundancy))
                planar = f"; {self.planar[j]}" if j in self.planar else ""
                found.append((float(o.sigma0), o.R, o.center, None, "resection", f"on {len(xy)} {what}{planar}"))
            else:
                tried.append(f"resection on its {len(xy)} {what} did not converge")
        except CloserangeError as error:
            rows = getattr(error, "rows", None)  # the points behind the camera, as rows of XYZ: named by their ids
            tried.append(f"resection on its {len(xy)} {what} failed: " + (
                str(error) if rows is None else f"points {_listed(np.asarray(self.pids)[use][rows])} lie behind the "
                "camera in the best solution; check the point numbering (two labels swapped?) and the image axes"))
        if (self.uncalibrated[j] and (not found or found[0][0] > FIT_SIGMA0) and len(xy) >= 6
                and _collinear(XYZ, "object", planar=DLT_RELIEF) is None):
            try:
                d = dlt(xy, XYZ, sigma=sigma, options=self.options)
                parts = d.decompose()
                if d.converged:
                    found.append((float(d.sigma0), parts.R, parts.center, parts.camera(), "dlt",
                                  f"on {len(xy)} {what} (f = {parts.f:.4g} mm from the DLT"
                                  + (f"; the resection with the given camera fits with sigma0 {found[0][0]:.3g})"
                                     if found else ")")))
            except CloserangeError as error:
                tried.append(f"the DLT on its {len(xy)} {what} failed: {error}")
        best = min((c[0] for c in found), default=np.inf)
        if best > FIT_SIGMA0:
            self.check_mirror(j, use, what, best)
        if not found:
            return self.fail(j, "; ".join(tried))
        # the DLT (no distortion, its own interior orientation) only where it fits clearly better: outliers among
        # intersected points inflate both fits alike
        sigma0, R, C, camera, method, detail = min(found, key=lambda c: c[0] * (DLT_GAIN if c[4] == "dlt" else 1))
        if sigma0 > CORRUPT_SIGMA0:
            return self.fail(j, f"its measurements do not fit a central projection of its {len(xy)} {what} "
                                f"(sigma0 {sigma0:.3g} times the a priori sigma; more than {CORRUPT_SIGMA0:g} is "
                                "refused)")
        if camera is not None:
            self.cams[j] = camera  # its rays: with the DLT's interior orientation
            self._vectors.pop(j, None)
        if tried and self.priors[j] is not None:
            detail += f" ({tried[0]})"
        return self.accept(j, R, C, method, detail)

    def vectors(self, j):
        """(n, 3) image vectors of image j's measurements with its camera (distortion corrected), cached."""
        if j not in self._vectors:
            self._vectors[j] = self.cams[j].image_vectors(self.xy[j])
        return self._vectors[j]

    def flipped(self, j, use):
        """The resection of image j on the points ``use`` with its y coordinates flipped about y0 (None where it
        fails)."""
        xy = self.xy[j, use].copy()
        xy[:, 1] = 2 * self.cams[j].y0 - xy[:, 1]
        try:
            return resection(xy, self.X[use], self.cams[j], sigma=self.sigma[j, use], options=self.options)
        except CloserangeError:
            return None

    def check_mirror(self, j, use, what, sigma0):
        """Refuse image j when its measurements fit a camera with y flipped (image y down, or a control frame of
        the other handedness) :data:`MIRROR_RATIO` times better than as given (``sigma0``). Points on a plane
        fit both alike (a mirrored network is then the true one reflected through the plane, which no fit can
        tell); points off the plane, even by a per mille as sxb's control, decide it."""
        flipped = self.flipped(j, use)
        if flipped is not None and flipped.converged and float(flipped.sigma0) <= min(FIT_SIGMA0,
                                                                                       sigma0 / MIRROR_RATIO):
            raise DegenerateGeometryError(
                f"image {self.ids[j]} is mirrored against the {what}: with its y axis flipped its {int(use.sum())} "
                f"{what} fit (resection sigma0 {float(flipped.sigma0):.3g}), as given they do not ({sigma0:.3g}); "
                f"{MIRROR_FIX}")

    def check_handedness(self):
        """Refuse a network that fits the control frame better mirrored: the resections on control points of all
        images resected on them, as given and with y flipped, compared by an F test of their v^T P v (same
        redundancy) at :data:`MIRROR_ALPHA`, the mirrored fit at least :data:`MIRROR_F` times better in sigma0^2
        (nearly level control, such as an aerial block's, gives each image only a weak hint; together they
        decide)."""
        import scipy.stats
        is_control = np.isin(np.arange(len(self.pids)), self.control_index)
        given = flipped = 0.0
        redundancy = 0
        for j, (sigma0, r) in self.control_fits.items():  # the images resected on their control points
            b = self.flipped(j, self.observed[j] & is_control) if self.oriented[j] else None
            if b is None:
                continue
            given, flipped, redundancy = given + sigma0 ** 2 * r, flipped + float(b.sigma0) ** 2 * r, redundancy + r
        if redundancy < 1 or flipped <= 0:
            return
        F = given / flipped
        if F > max(MIRROR_F, scipy.stats.f.isf(MIRROR_ALPHA, redundancy, redundancy)):
            raise DegenerateGeometryError(
                f"the network is mirrored against the control frame: the images' resections on their control "
                f"points fit {F:.3g} times better (v^T P v, redundancy {redundancy}) with image y flipped; "
                f"{MIRROR_FIX}")

    def intersect(self):
        """Linear intersection (:func:`closerange.orient.intersection.intersect_rays`) of the points whose
        oriented rays changed since their last intersection.

        A point whose rays are (nearly) parallel or whose intersection lies behind one of its images is left out
        of this step (no start value) and tried again when it has more rays; rays meeting at less than
        :data:`MIN_RAY_ANGLE` give a start that is marked narrow."""
        rays = self.observed & self.oriented[:, None]
        count = rays.sum(axis=0)
        free = ~np.isin(np.arange(len(self.pids)), self.fixed)
        todo = np.flatnonzero((count >= 2) & (count != self.rays_done) & free)
        if not len(todo):
            return
        self.rays_done[todo] = count[todo]
        image, which = np.nonzero(rays[:, todo])  # the rays, image by image
        v = np.concatenate([self.vectors(j)[todo[which[image == j]]] for j in np.unique(image)])
        d = np.einsum("kij,kj->ki", self.R[image], v)
        xyz, ev = intersect_rays(d, self.C[image], which, len(todo))
        parallel = ~np.isfinite(xyz[:, 0]) | (ev[:, 0] < (1 - np.cos(PARALLEL_RAYS)) / 2 * ev[:, -1])
        narrow = ev[:, 0] < (1 - np.cos(MIN_RAY_ANGLE)) / 2 * ev[:, -1]
        depth = np.einsum("kji,kj->ki", self.R[image], xyz[which] - self.C[image])[:, 2]
        behind = ~parallel & (np.bincount(which, ~(depth < 0), len(todo)) > 0)
        self.X[todo] = np.where((parallel | behind)[:, None], np.nan, xyz)
        self.narrow[todo] = narrow & ~parallel & ~behind
        for k in todo[parallel]:
            self.why[k] = "its rays are parallel"
        for k in todo[behind]:
            self.why[k] = "its intersection lies behind one of its images"
        for k in todo[~parallel & ~behind]:
            self.why.pop(k, None)

    @property
    def fixed(self):
        """Points whose coordinates are the given ones (control, in the object frame)."""
        return self.control_index if self.frame == "object" else np.zeros(0, np.int64)

    def grow(self):
        """Resect every image that sees enough intersected points, intersect what changed, until nothing
        changes."""
        while True:
            progress = False
            for j in sorted(self.candidates(), key=lambda j: -int((self.observed[j] & self.known).sum())):
                use = self.observed[j] & self.known
                if use.sum() >= MIN_TIE_RESECTION:
                    progress |= bool(self.resect(j, use, "intersected points"))
                    self.intersect()
            if not progress:
                return

    def reset_points(self):
        self.X[:] = np.nan
        self.rays_done[:] = 0
        self.narrow[:] = False

    def given(self):
        """Start from the images with a given approximation (object frame): they are accepted, their points
        intersected, and each is checked by its fit to the points the others intersect (a bad one is named and
        replaced by the closed form in :meth:`grow`)."""
        start = [j for j in self.candidates() if self.priors[j] is not None]
        if len(start) < 2:
            return False
        for j in start:
            self.R[j], self.C[j], self.oriented[j] = *self.priors[j], True
        self.intersect()
        bad = {}
        for j in start:
            use = self.observed[j] & self.known
            s0 = self._fit(j, *self.priors[j], use) if use.sum() >= MIN_TIE_RESECTION else np.inf
            if s0 > FIT_SIGMA0:
                bad[j] = s0
        if len(bad) > len(start) - 2:  # too few consistent approximations to start from
            self.oriented[start] = False
            self.R[start], self.C[start] = np.nan, np.nan
            self.reset_points()
            self.X[self.control_index] = self.control_xyz
            self.notes.extend(f"image {self.ids[j]}: its approximate orientation in project.toml does not fit the "
                              "measurements; ignored" for j in bad)
            return False
        for j in start:
            if j in bad:
                self.oriented[j] = False
                self.R[j], self.C[j] = np.nan, np.nan
                self.notes.append(f"image {self.ids[j]}: its approximate orientation in project.toml does not fit "
                                  f"the points of the other images (sigma0 {bad[j]:.3g} > {FIT_SIGMA0:g}): replaced "
                                  "by the closed form")
                self.priors[j] = None
            else:
                self.methods.append({"image": str(self.ids[j]), "method": "given approximation",
                                     "detail": "from project.toml, checked against the points of the other images"})
        self.rays_done[:] = 0
        self.intersect()
        return True

    def relative(self):
        """Start a model frame from the pair with the most common points whose relative orientation fits."""
        free = self.candidates()
        pairs = [(int((self.observed[a] & self.observed[b]).sum()), a, b) for i, a in enumerate(free)
                 for b in free[i + 1:]]
        for shared, a, b in sorted(pairs, reverse=True)[:6]:
            if shared < MIN_RELATIVE:
                break
            common = self.observed[a] & self.observed[b]
            s = float(np.sqrt(np.mean(np.concatenate([self.sigma[a, common], self.sigma[b, common]]) ** 2)))
            try:
                ro = relative_orientation(self.xy[a, common], self.xy[b, common], self.cams[a], self.cams[b],
                                          sigma=s, options=self.options)
            except CloserangeError:
                continue
            if not ro.converged or ro.sigma0 > CORRUPT_SIGMA0:
                continue
            self.frame = "model"
            self.reset_points()
            self.R[a], self.C[a] = np.eye(3), 0.0
            self.R[b], self.C[b] = ro.R, ro.baseline
            self.oriented[[a, b]] = True
            detail = f"with {self.ids[b]} on {shared} common points (model frame of the pair, base 1)"
            self.methods.append({"image": str(self.ids[a]), "method": "relative orientation", "detail": detail})
            self.methods.append({"image": str(self.ids[b]), "method": "relative orientation",
                                 "detail": f"with {self.ids[a]} (the right image of the pair)"})
            self.intersect()
            return True
        return False

    def strip_chain(self):
        """Lu Jue's chain (sections 3.1-3.5) over the images in project order, where they form a strip."""
        imgs = self.candidates()
        obs = self.observed[imgs]
        if len(imgs) < 2 or len(self.control_index) < 3:
            return False
        if any((obs[j] & obs[j + 1]).sum() < MIN_RELATIVE for j in range(len(imgs) - 1)) or any(
                not (obs[j] & obs[j + 1] & obs[j + 2]).any() for j in range(len(imgs) - 2)):
            return False
        pts = np.flatnonzero(obs.sum(axis=0) >= 2)
        ctrl = [k for k in self.control_index if k in pts]
        if len(ctrl) < 3:
            return False
        ip = ImagePoints(tuple(self.ids[j] for j in imgs), tuple(self.pids[k] for k in pts),
                         self.xy[imgs][:, pts])
        s = float(np.sqrt(np.mean(self.sigma[imgs][:, pts][obs[:, pts]] ** 2)))
        try:
            chain = analytical_chain(ip, [self.cams[j] for j in imgs],
                                     {self.pids[k]: self.control_xyz[list(self.control_index).index(k)]
                                      for k in ctrl}, sigma=s, options=self.options)
        except CloserangeError:
            return False
        if max(float(r.sigma0) for r in chain.resections) > CORRUPT_SIGMA0:
            return False
        self.R[imgs], self.C[imgs], self.oriented[imgs] = chain.R, chain.centers, True
        self.X[pts] = chain.xyz
        self.rays_done[pts] = obs[:, pts].sum(axis=0)
        names = [str(self.ids[j]) for j in imgs]
        for i, name in enumerate(names):
            self.methods.append({"image": name, "method": "strip chain", "detail": (
                f"relative orientations, bridging and strip formation over {', '.join(names)}, absolute "
                f"orientation on {len(ctrl)} control points, resection (Lu Jue 3.1-3.5)")})
        return True

    def absolute(self):
        """Carry a model frame onto the control points (Lu Jue 3.5, eq. 18), or where there are none onto the
        observed perspective centres (GNSS: ``centers``); refuse a mirrored network."""
        if not len(self.control_index):
            index, given = self.centers
            j = [i for i, k in enumerate(index) if self.oriented[k]]
            if len(j) < 3:
                return len(j)
            model, target = self.C[[index[i] for i in j]], np.asarray(given, dtype=float)[j]
            names = [f"the centre of image {self.ids[index[i]]}" for i in j]
        else:
            ctrl = self.control_index[self.known[self.control_index]]
            if len(ctrl) < 3:
                return len(ctrl)
            pick = [list(self.control_index).index(k) for k in ctrl]
            model, target, names = self.X[ctrl], self.control_xyz[pick], [self.pids[k] for k in ctrl]
        sim = absolute_orientation(model, target, options=self.options)
        _check_handedness(model, target, sim, names)
        self.X = sim.transform(self.X)
        self.C = sim.transform(self.C)
        self.R = sim.R @ self.R
        self.frame = "object"
        self.X[self.control_index] = self.control_xyz
        return len(model)


#: a model that a reflection fits this many times better (RMS, or sigma0 of a resection with y flipped) than
#: as given is mirrored
MIRROR_RATIO = 5.0
#: the significance of the F test of the control-point resections with y flipped against as given, and the least
#: ratio of their v^T P v that refuses a network as mirrored
MIRROR_ALPHA, MIRROR_F = 0.001, 2.0
#: how the fix of a mirrored network is said
MIRROR_FIX = ("image y must point up (pixels: y = -row * pixel_size, which units = \"pixels\" does; in mm the "
              "principal point's y also up), and the control frame must be right-handed (X, Y, Z as east, north, "
              "up; not X, Y swapped or Z down)")


def _check_handedness(model, control, similarity, names):
    """Refuse a model that a reflection carries onto the control points :data:`MIRROR_RATIO` times better (RMS)
    than the similarity does (:func:`closerange.orient.minimal.umeyama` with ``det = -1``)."""
    if len(model) < 4 or _collinear(control, "object", planar=COPLANAR) is not None:
        return
    scale, mirror, translation = umeyama(model, control, reflection=True)
    rms_mirror = np.sqrt(np.mean(np.sum((control - translation - scale * model @ mirror.T) ** 2, axis=1)))
    rms = np.sqrt(np.mean(np.sum(similarity.residuals ** 2, axis=-1)))
    if rms > MIRROR_RATIO * max(rms_mirror, 1e-12 * np.abs(control - control.mean(axis=0)).max()):
        raise DegenerateGeometryError(
            f"the network is mirrored against the control frame: a reflection fits control points "
            f"{_listed(names, 6)} with RMS {rms_mirror:.3g}, a similarity only with {rms:.3g}; {MIRROR_FIX}")


def _collinear(points, what, planar=0.0):
    """A reason if ``points`` (p, 2 or 3) are (nearly) collinear, or with ``planar`` > 0 flatter than that (the
    smallest over the largest singular value of the centred points), else None."""
    points = np.asarray(points, dtype=float)
    s = np.linalg.svd(points - points.mean(axis=0), compute_uv=False)
    if len(points) < 3 or s[1] <= 1e-6 * s[0]:
        return f"collinear in the {what}"
    if planar and (len(s) < 3 or s[2] <= planar * s[0]):
        return f"coplanar in the {what}"
    return None


def _planar_start(net):
    """Zhang's closed-form interior orientation (:func:`closerange.orient.planar.planar_interior_orientation`)
    for the images whose principal distance is calibrated and whose control points (4 or more) are coplanar,
    when 3 or more images of one camera are such: their cameras' ``f, x0, y0`` replaced before the resections,
    the start recorded in ``net.planar`` (image index -> detail), which the resections' details repeat."""
    is_control = np.isin(np.arange(net.observed.shape[1]), net.control_index)
    groups = {}
    for j in np.flatnonzero(net.uncalibrated):
        use = net.observed[j] & is_control
        if use.sum() >= 4 and _collinear(net.X[use], "object", planar=COPLANAR) == "coplanar in the object":
            groups.setdefault(net.cams[j], []).append(j)
    for nominal, imgs in groups.items():
        if len(imgs) < MIN_VIEWS_PRINCIPAL_POINT:
            continue
        use = [net.observed[j] & is_control for j in imgs]
        try:
            io = planar_interior_orientation([net.xy[j, u] for j, u in zip(imgs, use)], [net.X[u] for u in use],
                                             nominal)
        except CloserangeError:
            continue
        camera = Camera(io.f, io.x0 if io.principal_point == "estimated" else nominal.x0,
                        io.y0 if io.principal_point == "estimated" else nominal.y0, nominal.distortion)
        what = "f and principal point" if io.principal_point == "estimated" else "f"
        for j in imgs:
            net.cams[j] = camera
            net.planar[j] = (f"interior orientation started in closed form from {len(imgs)} views of planar "
                             f"control (Zhang 2000: {what}, f = {io.f:.4g} instead of the nominal {nominal.f:.4g})")


def orient_network(image_points, cameras, control, sigma=None, uncalibrated=None, priors=None, options=None,
                   centers=((), ())):
    """Orient every image of a network and intersect its points, with no approximate values.

    The order (each step starts in closed form, so any rotation works):

    1. resection (Lu Jue section 2) of every image that sees at least
       :data:`MIN_CONTROL_RESECTION` control points, with the image's camera
       (its distortion applied to the measurements), also when the camera is
       to be calibrated; where the camera is uncalibrated (``uncalibrated``),
       the resection fails its fit test (sigma0 above :data:`FIT_SIGMA0`)
       and 6 or more non-coplanar points are seen, the DLT too (Okamoto eq.
       1, decomposed), kept where it fits :data:`DLT_GAIN` times better;
    2. where no image can be resected: the images with a given approximation
       (``priors``, in the object frame), checked against each other; else
       Lu Jue's strip chain (:func:`analytical_chain`) if the images, in
       their order, form a strip; else the relative orientation of the pair
       with the most common points (a model frame);
    3. alternately: linear intersection of the points whose oriented rays
       changed (a point behind an image or with parallel rays is left out of
       the step and tried again with more rays; rays less than
       :data:`MIN_RAY_ANGLE` apart give a narrow start, not used for
       resections) and resection of every image that sees
       :data:`MIN_TIE_RESECTION` intersected points; a given approximation
       of an image is used there when it fits (else named and replaced);
    4. in a model frame, absolute orientation on the control points (eq. 18), or where there are none on the
       observed perspective centres (``centers``, GNSS).

    An image that cannot be oriented is named with the reason (too few
    points, collinear points, no convergence, or measurements that do not fit
    a central projection: ``sigma0`` above :data:`CORRUPT_SIGMA0`); the
    others are still oriented.

    Parameters
    ----------
    image_points : ImagePoints
        ``xy`` (m, n, 2) mm, NaN where not measured.
    cameras : sequence of Camera
        One per image.
    control : (index (c,), XYZ (c, 3))
        Point indices of the control points and their coordinates.
    sigma : array_like, shape (m, n, 2), optional
        Standard deviations of the image coordinates, mm (default 1).
    uncalibrated : array_like of bool, shape (m,), optional
        Images whose camera's principal distance is to be estimated.
    priors : sequence of (R (3, 3), center (3,)) or None, optional
        Given approximate orientations (object frame), one per image.
    centers : (image indices, centres (3,) each), optional
        Observed perspective centres (GNSS): without control points, the model frame is carried onto them
        (at least 3 oriented images).
    options : closerange.lsq.Options, optional

    Returns
    -------
    NetworkOrientation

    Raises
    ------
    InputError
        A model frame with fewer than 3 intersected control points when
        control points are given.
    DegenerateGeometryError
        A network mirrored against the control frame (image y down, or a
        left-handed control frame).
    """
    m, n = image_points.observed.shape
    sigma = np.ones((m, n, 2)) if sigma is None else np.broadcast_to(np.asarray(sigma, dtype=float), (m, n, 2))
    uncalibrated = np.zeros(m, bool) if uncalibrated is None else np.asarray(uncalibrated, bool)
    priors = [None] * m if priors is None else [None if p is None else (np.asarray(p[0], float),
                                                                        np.asarray(p[1], float)) for p in priors]
    index, xyz = (np.asarray(c) for c in control)
    net = _Network(image_points, list(cameras), sigma, index, np.asarray(xyz, float).reshape(-1, 3),
                   uncalibrated, priors, options)
    net.centers = (list(centers[0]), list(centers[1]))
    net.X[net.control_index] = net.control_xyz
    _planar_start(net)
    is_control = np.isin(np.arange(n), net.control_index)
    for j in sorted(net.candidates(), key=lambda j: -int((net.observed[j] & is_control).sum())):
        use = net.observed[j] & is_control
        if use.sum() >= MIN_CONTROL_RESECTION:
            net.resect(j, use, "control points")
    if net.oriented.any():
        net.check_handedness()
        net.intersect()
    elif not net.given() and not net.strip_chain():
        net.reset_points()
        net.relative()
    net.grow()
    while net.frame == "model" and (len(net.control_index) or len(net.centers[0])):
        found = net.absolute()
        if net.frame == "model":
            raise InputError(f"the oriented images see {found} of the control points in two images or more; "
                             "absolute orientation needs 3" if len(net.control_index) else
                             f"{found} oriented images have observed centres; absolute orientation needs 3")
        net.rays_done[:] = 0
        net.intersect()
        net.grow()
    for j in net.candidates():
        seen = int((net.observed[j] & net.known).sum())
        net.fail(j, f"it sees {seen} points with known coordinates (control or intersected from the oriented "
                    f"images); resection needs {MIN_CONTROL_RESECTION} control or {MIN_TIE_RESECTION} intersected "
                    "points" if net.oriented.any() else "no image pair could be relatively oriented")
    failed = [{"image": str(net.ids[j]), "reason": reason} for j, reason in sorted(net.failed.items())]
    left_out = [{"point": str(net.pids[k]), "reason": reason} for k, reason in sorted(net.why.items())
                if not np.isfinite(net.X[k, 0])]
    return NetworkOrientation(net.ids, net.pids, net.R, net.C, net.X, net.oriented, net.methods, failed, net.frame,
                              net.cams, left_out, tuple(str(net.pids[k]) for k in np.flatnonzero(net.narrow)),
                              net.notes, dict(net.planar))
