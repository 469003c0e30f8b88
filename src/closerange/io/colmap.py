"""COLMAP text models: read, write, and convert to closerange's conventions.

A COLMAP sparse model in text form is a directory with three files. Lines
starting with ``#`` are comments (COLMAP writes a three- or four-line header),
fields are separated by spaces, numbers have 17 significant digits::

    cameras.txt   CAMERA_ID MODEL WIDTH HEIGHT PARAMS[]
    images.txt    IMAGE_ID QW QX QY QZ TX TY TZ CAMERA_ID NAME      two lines per image: this one,
                  POINTS2D[] as (X, Y, POINT3D_ID)                  then the 2-D points (-1: no 3-D point)
    points3D.txt  POINT3D_ID X Y Z R G B ERROR TRACK[] as (IMAGE_ID, POINT2D_IDX)

closerange reads and writes these three files exactly as COLMAP writes them
(a model written by COLMAP and read by :func:`read_colmap` is written back
byte for byte by :func:`write_colmap`). COLMAP >= 3.12 also writes
``rigs.txt`` and ``frames.txt``; images.txt holds every image's pose in any
case, so closerange does not need them (and COLMAP reads a directory without
them as one rig per camera and one frame per image). The camera models read
are (parameters in COLMAP's order)::

    SIMPLE_PINHOLE  f, cx, cy                 SIMPLE_RADIAL  f, cx, cy, k
    PINHOLE         fx, fy, cx, cy            RADIAL         f, cx, cy, k1, k2
    OPENCV          fx, fy, cx, cy, k1, k2, p1, p2

COLMAP's conventions
--------------------
* Pixels: x right (column), y down (row), origin at the upper-left *corner*
  of the image, so the centre of the upper-left pixel is (0.5, 0.5).
* Camera frame: x right, y down, looking along +z. images.txt stores the
  world -> camera rotation ``R_cw`` as a unit quaternion ``QW QX QY QZ``
  (Hamilton, scalar first) and the translation ``T``: ``X_cam = R_cw X + T``;
  the projection centre is ``-R_cw^T T``.
* Projection (the "forward" model, distorting the projected point):
  ``u = X_cam_x / X_cam_z``, ``v = X_cam_y / X_cam_z``, ``r^2 = u^2 + v^2``,
  ``u_d = u + u (k1 r^2 + k2 r^4) + 2 p1 u v + p2 (r^2 + 2 u^2)``,
  ``v_d = v + v (k1 r^2 + k2 r^4) + 2 p2 u v + p1 (r^2 + 2 v^2)``,
  pixel ``(fx u_d + cx, fy v_d + cy)`` (one ``f`` and fewer terms for the
  simpler models).

Conversion to closerange (DESIGN.md)
------------------------------------
* Image coordinates ``x = col * pixel_size``, ``y = -row * pixel_size``
  (:func:`pixels_to_image`): closerange's pixel origin is the image corner
  too, so there is no half-pixel shift (OpenCV's origin, the centre of the
  first pixel, would need one).
* closerange's image frame looks along -z with y up: it is COLMAP's camera
  frame turned half round its x axis, ``u = F X_cam`` with
  ``F = diag(1, -1, -1)``. With ``R`` mapping image-space vectors to object
  space, ``X - C = lambda R (x - x0, y - y0, -f)``, that gives
  ``R = R_cw^T F`` and ``C = -R_cw^T T`` and back ``R_cw = F R^T``,
  ``T = -R_cw C`` (:func:`pose_to_closerange`, :func:`pose_from_closerange`).
* Interior orientation: ``f = fy * pixel_size``, ``x0 = cx * pixel_size``,
  ``y0 = -cy * pixel_size`` and, when ``fx != fy``, Brown's affinity
  ``b1 = fy / fx - 1``: the affinity-corrected measured point is then exactly
  ``f (u_d, -v_d)``, so the two focal lengths convert without error.
* Distortion: COLMAP's forward model distorts the projection, closerange's
  :class:`closerange.Brown` corrects the measurement, and the one is not the
  other's inverse in closed form. :func:`camera_to_closerange` and
  :func:`camera_from_closerange` fit the target model's coefficients by
  linear least squares over a 33 x 33 grid spanning the image format and
  return the fit's RMS in pixels; zero distortion converts exactly. Measured
  on a 1000 x 800 image with f = 1000 px (tests/fileio/test_colmap.py, against
  pycolmap's projection): SIMPLE_RADIAL k = 0.05 -> 1.5e-5 px, RADIAL (0.05,
  -0.01) -> 8e-5 px, OPENCV with p1 = 0.001, p2 = -0.0005 -> 0.007 px (the
  inverse of decentering is not of Brown's form); the other way, a Brown
  correction of 2.6 px at the corner -> RADIAL 0.006 px, SIMPLE_RADIAL
  0.057 px (one coefficient cannot hold the inverse's r^5 term).

The modules: :mod:`closerange.io.colmap_model` (the model's types),
:mod:`closerange.io.colmap_text` (the three text files, read and written),
:mod:`closerange.io.colmap_convert` (poses, pixels and cameras converted);
this one converts whole models to a project and results back, and
re-exports the public names of the others.

References
----------
J. L. Schoenberger, J.-M. Frahm, "Structure-from-Motion Revisited", CVPR 2016;
colmap.github.io/format.html (the text format) and COLMAP's
``src/colmap/scene/reconstruction_io_text.cc`` and ``sensor/models.h``.
Lu Jue's paper, eq. 1 (collinearity) and eq. 2 (the rotation matrix).
"""
from __future__ import annotations

import numpy as np

from .. import rotation
from ..exceptions import InputError
from .colmap_convert import (_array, _forward, _positive, camera_from_closerange,
                             camera_to_closerange, forward_distortion, image_to_pixels, pixels_to_image,
                             pose_from_closerange, pose_to_closerange)
from .colmap_model import CAMERA_MODELS, ColmapCamera, ColmapImage, ColmapModel, _first_repeat, _lookup
from .colmap_text import read_colmap, write_colmap
from .project import CameraSpec, DatumSpec, ImagePointTable, ImageSpec, ObjectPointTable, Project

__all__ = [
    "CAMERA_MODELS", "ColmapCamera", "ColmapImage", "ColmapModel", "read_colmap", "write_colmap",
    "pose_to_closerange", "pose_from_closerange", "pixels_to_image", "image_to_pixels",
    "camera_to_closerange", "camera_from_closerange", "forward_distortion", "colmap_to_project", "update_colmap",
    "results_to_colmap",
]


# --------------------------------------------------------------------------
# projects and results
# --------------------------------------------------------------------------
def colmap_to_project(model, object_points=None, sigma_px=1.0, pixel_size=1.0, name="colmap"):
    """A closerange project from a COLMAP model: to adjust it rigorously, georeferenced or free.

    * One :class:`~closerange.io.project.CameraSpec` per COLMAP camera,
      named by its CAMERA_ID, converted by :func:`camera_to_closerange` and
      written in pixels (``units = "pixels"``: f, x0 = cx and y0 = cy as
      COLMAP has them), nothing to calibrate, ``sigma = sigma_px``.
    * One :class:`~closerange.io.project.ImageSpec` per image (NAME, its
      camera), in the model's order.
    * The image points: every 2-D point that has a 3-D point, named by its
      POINT3D_ID (a string), converted by :func:`pixels_to_image`.
    * Without ``object_points``: the COLMAP points as tie points with their
      coordinates, the COLMAP poses as approximate exterior orientation
      (:func:`pose_to_closerange`), datum ``inner-7`` (COLMAP's frame, its
      scale and orientation free). With ``object_points`` (control and check
      points named by COLMAP POINT3D_IDs, in the object frame): those points,
      datum ``control``, and no approximations at all, since COLMAP's frame
      is not the object frame (closerange needs none; the other points are
      tie points without approximate coordinates).

    Parameters
    ----------
    model : ColmapModel
    object_points : closerange.io.project.ObjectPointTable, optional
    sigma_px : float
        Image-measurement standard deviation, pixels.
    pixel_size : float
        mm per pixel (1.0: image coordinates in pixels, y up).
    name : str
        The project's name.

    Returns
    -------
    closerange.io.project.Project
        ``warnings`` names each camera whose distortion converts with a fit
        RMS above a tenth of ``sigma_px``.

    Raises
    ------
    InputError
        Not a ColmapModel, bad sigma or pixel size, an object point that is
        not a 3-D point of the model, a camera that cannot be converted.

    Examples
    --------
    >>> camera = ColmapCamera(1, "SIMPLE_PINHOLE", 640, 480, (500.0, 320.0, 240.0))
    >>> images = [ColmapImage(i, [1, 0, 0, 0], [-i, 0, 5], 1, f"{i}.jpg", [[320 - 100 * i, 240]], [7])
    ...           for i in (1, 2)]
    >>> model = ColmapModel([camera], images, [7], [[0, 0, 0]], [[255, 0, 0]], [0.5], [2], [[1, 0], [2, 0]])
    >>> project = colmap_to_project(model, pixel_size=0.01)
    >>> project.image_points.point.tolist(), project.image_points.xy.tolist()
    (['7', '7'], [[2.2, -2.4], [1.2, -2.4]])
    >>> project.images[1].center, project.datum.kind
    ((2.0, 0.0, -5.0), 'inner-7')
    """
    if not isinstance(model, ColmapModel):
        raise InputError(f"model must be a ColmapModel, got {type(model).__name__}")
    sigma_px, ps = _positive(sigma_px, "sigma_px"), _positive(pixel_size)
    cameras, warnings = [], []
    for c in model.cameras:
        camera, rms = camera_to_closerange(c, ps)
        cameras.append(CameraSpec(str(c.camera_id), camera, (), sigma_px * ps, units="pixels", pixel_size=ps,
                                  format=(c.width * ps, c.height * ps)))
        if rms > 0.1 * sigma_px:
            warnings.append(f"camera {c.camera_id} ({c.model}): its distortion converts to Brown's correction "
                            f"with a fit RMS of {rms:.2g} px, more than a tenth of sigma_px = {sigma_px:g}")
    observed = [im.point3D_ids >= 0 for im in model.images]
    image_points = ImagePointTable(
        np.repeat([im.name for im in model.images], [int(k.sum()) for k in observed]).astype(str),
        np.concatenate([im.point3D_ids[k] for im, k in zip(model.images, observed)] + [[]]).astype(np.int64)
        .astype(str),
        pixels_to_image(np.concatenate([im.xy[k] for im, k in zip(model.images, observed)] + [np.empty((0, 2))]),
                        ps),
        np.full((sum(int(k.sum()) for k in observed), 2), sigma_px * ps))
    if object_points is None:
        R, centers = pose_to_closerange(np.reshape([im.qvec for im in model.images], (-1, 4)),
                                        np.reshape([im.tvec for im in model.images], (-1, 3)))
        angles = rotation.to_angles(R)
        images = [ImageSpec(im.name, str(im.camera_id), tuple(c), tuple(a))
                  for im, c, a in zip(model.images, (centers + 0.0).tolist(), (angles + 0.0).tolist())]
        n = len(model.point3D_ids)
        object_points = ObjectPointTable(model.point3D_ids.astype(str), model.xyz, np.full((n, 3), np.nan),
                                         np.full(n, "tie"))
        datum = DatumSpec("inner-7")
    else:
        if not isinstance(object_points, ObjectPointTable):
            raise InputError(f"object_points must be an ObjectPointTable, got {type(object_points).__name__}")
        foreign = np.nonzero(~np.isin(object_points.point, model.point3D_ids.astype(str)))[0]
        if foreign.size:
            raise InputError(f"object_points point {str(object_points.point[foreign[0]])!r} is not a 3-D point of the "
                             "COLMAP model (control and check points are named by their POINT3D_ID)")
        images = [ImageSpec(im.name, str(im.camera_id)) for im in model.images]
        datum = DatumSpec("control")
    return Project(name, tuple(cameras), tuple(images), image_points, object_points, datum, warnings=tuple(warnings))


def update_colmap(model, R, centers, points, point_ids, cameras=None, pixel_size=1.0):
    """A COLMAP model with a closerange result written into it.

    The poses of all images (:func:`pose_from_closerange`), the coordinates
    of the points ``point_ids``, and the cameras if given
    (:func:`camera_from_closerange`, each in its COLMAP model). Points of the
    model that are not in ``point_ids`` (left out or rejected by the
    adjustment) are removed, with their tracks, and their 2-D points get the
    POINT3D_ID -1; ERROR becomes each point's mean reprojection error under
    the new parameters (COLMAP's projection, pixels; a point behind a camera
    counts with its projection, where COLMAP would count "infinite"); the
    rest is kept. The quaternions have ``QW >= 0``.

    Parameters
    ----------
    model : ColmapModel
    R : array_like (m, 3, 3)
        Image -> object rotations, one per image of ``model``, in its order.
    centers : array_like (m, 3)
    points : array_like (p, 3)
    point_ids : array_like (p,)
        POINT3D_IDs (integers, or strings as in :func:`colmap_to_project`).
    cameras : sequence of closerange.Camera, optional
        One per camera of ``model``, in its order.
    pixel_size : float
        mm per pixel of the cameras' image coordinates.

    Returns
    -------
    ColmapModel

    Raises
    ------
    InputError
        Wrong shapes or counts, an unknown or repeated point id, a rotation
        that is not one, a camera COLMAP's model cannot hold, a point in the
        plane of a camera that sees it.

    Examples
    --------
    >>> camera = ColmapCamera(1, "SIMPLE_PINHOLE", 640, 480, (500.0, 320.0, 240.0))
    >>> images = [ColmapImage(i, [1, 0, 0, 0], [-i, 0, 5], 1, f"{i}.jpg", [[320 - 100 * i, 240]], [7])
    ...           for i in (1, 2)]
    >>> model = ColmapModel([camera], images, [7], [[0.1, 0, 0]], [[255, 0, 0]], [10.0], [2], [[1, 0], [2, 0]])
    >>> R, centers = pose_to_closerange([im.qvec for im in images], [im.tvec for im in images])
    >>> new = update_colmap(model, R, centers, [[0.0, 0.0, 0.0]], ["7"])
    >>> new.xyz.tolist(), new.error.tolist()
    ([[0.0, 0.0, 0.0]], [0.0])
    """
    if not isinstance(model, ColmapModel):
        raise InputError(f"model must be a ColmapModel, got {type(model).__name__}")
    m = len(model.images)
    R, centers = _array(R, "R", (3, 3)), _array(centers, "centers", (3,))
    if R.shape != (m, 3, 3) or centers.shape != (m, 3):
        raise InputError(f"R and centers must have shapes ({m}, 3, 3) and ({m}, 3) for the {m} images, got "
                         f"{R.shape} and {centers.shape}")
    qvecs, tvecs = pose_from_closerange(R, centers)
    points = _array(points, "points", (3,))
    ids = np.asarray(point_ids).astype(str).reshape(-1)
    if points.shape != (len(ids), 3):
        raise InputError(f"points must have shape ({len(ids)}, 3) for the {len(ids)} point_ids, got {points.shape}")
    known = model.point3D_ids.astype(str)
    unknown = np.nonzero(~np.isin(ids, known))[0]
    if unknown.size:
        raise InputError(f"point_ids[{unknown[0]}] = {str(ids[unknown[0]])!r} is not a 3-D point of the COLMAP "
                         "model")
    repeat = _first_repeat(ids)
    if repeat:
        raise InputError(f"point_ids[{repeat[0]}] = {str(ids[repeat[0]])!r} repeats point_ids[{repeat[1]}]")
    new_cameras = model.cameras
    if cameras is not None:
        cameras = list(cameras)
        if len(cameras) != len(model.cameras):
            raise InputError(f"cameras must hold one closerange.Camera per COLMAP camera ({len(model.cameras)}), "
                             f"got {len(cameras)}")
        new_cameras = tuple(camera_from_closerange(cam, c.model, c.width, c.height, pixel_size, c.camera_id)[0]
                            for cam, c in zip(cameras, model.cameras))
    row, keep = _lookup(ids, known)
    xyz = points[row[keep]]
    element_kept = np.repeat(keep, model.track_lengths)
    images = tuple(ColmapImage(im.image_id, q, t, im.camera_id, im.name, im.xy,
                               np.where(np.isin(im.point3D_ids, model.point3D_ids[~keep]), -1, im.point3D_ids))
                   for im, q, t in zip(model.images, qvecs, tvecs))
    track, lengths = model.track[element_kept], model.track_lengths[keep]
    error = _reprojection_errors(new_cameras, images, xyz, lengths, track, model.error[keep])
    return ColmapModel(new_cameras, images, model.point3D_ids[keep], xyz, model.rgb[keep], error, lengths, track)


def _reprojection_errors(cameras, images, xyz, lengths, track, old):
    """Each point's mean reprojection error (pixels) by COLMAP's projection; ``old`` where the track is empty."""
    position = _lookup(np.array([im.image_id for im in images], dtype=np.int64), track[:, 0])[0]
    camera_row = {c.camera_id: k for k, c in enumerate(cameras)}
    per_camera = np.array([c.intrinsics + c.distortion for c in cameras]).reshape(-1, 8)
    K = per_camera[[camera_row[im.camera_id] for im in images]][position].T  # (8, t)
    q = np.reshape([im.qvec for im in images], (-1, 4))[position]
    t = np.reshape([im.tvec for im in images], (-1, 3))[position]
    owner = np.repeat(np.arange(len(xyz)), lengths)
    X = np.einsum("eij,ej->ei", rotation.from_quaternion(q / np.linalg.norm(q, axis=-1, keepdims=True)),
                  xyz[owner]) + t
    with np.errstate(divide="ignore", invalid="ignore"):
        ud, vd, _ = _forward(K[4:], X[:, 0] / X[:, 2], X[:, 1] / X[:, 2])
    offsets = np.concatenate([[0], np.cumsum([len(im.xy) for im in images])])
    observed = np.concatenate([im.xy for im in images] + [np.empty((0, 2))])[offsets[position] + track[:, 1]]
    distance = np.hypot(K[0] * ud + K[2] - observed[:, 0], K[1] * vd + K[3] - observed[:, 1])
    bad = np.nonzero(~np.isfinite(distance))[0]
    if bad.size:
        raise InputError(f"3-D point row {owner[bad[0]]} lies in the plane of image {track[bad[0], 0]}'s camera "
                         "(depth 0): it cannot be projected")
    sums = np.bincount(owner, weights=distance, minlength=len(xyz))
    return np.where(lengths > 0, sums / np.maximum(lengths, 1), old)


def results_to_colmap(model, figures, pixel_size=1.0):
    """:func:`update_colmap` from the figures of ``closerange adjust`` (its ``result.json``).

    ``figures`` must come from a project made by :func:`colmap_to_project`
    of ``model`` (images by NAME, points by POINT3D_ID, cameras by
    CAMERA_ID); every image of the model must have been oriented. The angles
    are converted back with the figures' own convention and unit.

    Raises
    ------
    InputError
        An image of the model that the figures do not hold (not oriented,
        named in ``failed_images``), or figures of another project.
    """
    from ..camera import Brown, Camera
    from ..rotation import from_angles

    try:
        images = {i["image"]: i for i in figures["images"]}
        failed = {f["image"]: f["reason"] for f in figures["failed_images"]}
    except (KeyError, TypeError) as error:
        raise InputError(f"the figures are not those of closerange adjust (missing or bad {error})") from None
    missing = [im.name for im in model.images if im.name not in images]
    if missing:
        why = "; ".join(f"{name}: {failed[name]}" if name in failed else f"{name}: not in the results"
                        for name in missing[:5])
        raise InputError(f"the results hold no orientation for {len(missing)} image(s) of the COLMAP model "
                         f"({why}): COLMAP needs a pose for every image")
    try:
        angles = figures["angles"]
        chosen = [images[im.name] for im in model.images]
        a = np.array([i["angles"] for i in chosen], dtype=float)
        a = np.radians(a) if angles["unit"] == "deg" else a
        R = from_angles(a[:, 0], a[:, 1], a[:, 2], angles["convention"])
        centers = np.array([i["center"] for i in chosen], dtype=float)
        points = figures["points"]
        by_id = {c["camera"]: c["parameters"] for c in figures["cameras"]}
        cameras = None
        if all(str(c.camera_id) in by_id for c in model.cameras):
            cameras = []
            for c in model.cameras:
                v = {k: p["value"] for k, p in by_id[str(c.camera_id)].items()}
                brown = Brown(**{k: v[k] for k in Brown.__dataclass_fields__})
                cameras.append(Camera(v["f"], v["x0"], v["y0"], brown))
    except (KeyError, TypeError, ValueError) as error:
        raise InputError(f"the figures are not those of closerange adjust (missing or bad {error})") from None
    return update_colmap(model, R, centers, [p["XYZ"] for p in points], [p["point"] for p in points],
                         cameras=cameras, pixel_size=pixel_size)
