"""Synthetic side-view frames of the actuator, with their ground truth.

World frame (the simulator's): bottom cap at z = 0, tube axis +z, bending in the x-z
plane. The camera sits on the -y side looking along +y; with no tilt or roll, image right
is world +x and image up is world +z. A positive ``angle_deg`` bends the tube toward +x,
which a viewer sees as a clockwise turn of the top cover, so ``truth.signed_angle_deg``
(counter-clockwise positive, the measurement's convention) is then negative.

Scene: silicone tube (radius R, lattice texture of m x n cells, NPR on one half and PPR on
the side it bends toward), a dark fixed bottom cover and a dark rigid top cover, each
carrying a white plate with an ArUco marker facing the camera (plane y = -(R + 3) mm).

Rendering is exact where the measurement needs it: the marker plates are drawn by a
homography of the marker texture under the pinhole camera, lens distortion is applied by
an exact inverse map, and the ground-truth corners are projected with the same model.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field

import cv2
import numpy as np

ARUCO_DICTS = {
    name: getattr(cv2.aruco, name)
    for name in dir(cv2.aruco)
    if name.startswith("DICT_") and isinstance(getattr(cv2.aruco, name), int)
}


def aruco_dictionary(name: str):
    if name not in ARUCO_DICTS:
        raise ValueError(f"unknown ArUco dictionary {name!r}")
    return cv2.aruco.getPredefinedDictionary(ARUCO_DICTS[name])


def marker_modules(dictionary: str) -> int:
    """Modules across a marker including its one-module black border (6 for 4x4)."""
    return aruco_dictionary(dictionary).markerSize + 2


@dataclass
class Scene:
    """The actuator and its covers as the camera sees them (all lengths in mm)."""

    length_mm: float = 80.0
    radius_mm: float = 15.0
    m: int = 16
    n: int = 8
    cover_mm: float = 6.0  # cover thickness along the axis
    cover_width_mm: float = 34.0
    marker_mm: float = 20.0  # black square side of each marker
    quiet_modules: float = 1.0  # white margin around each marker, in marker modules
    dictionary: str = "DICT_4X4_50"
    base_id: int = 0
    tip_id: int = 1
    tube_grey: float = 215.0
    beam_grey: float = 165.0
    cover_grey: float = 32.0
    background_grey: float = 62.0

    @property
    def plate_mm(self) -> float:
        mod = self.marker_mm / marker_modules(self.dictionary)
        return self.marker_mm + 2 * self.quiet_modules * mod

    @property
    def marker_plane_y_mm(self) -> float:
        return -(self.cover_width_mm / 2 + 1.0)


@dataclass
class CameraModel:
    """Pinhole camera looking at the bending plane.

    px_per_mm is the scale at the marker plane; tilt_x/tilt_y turn the camera about its
    horizontal/vertical image axes (so the camera is no longer square to the plane),
    roll turns it about the optical axis. dist = OpenCV (k1, k2, p1, p2, k3).
    center_mm is the (x, z) point of the plane at the image centre.
    """

    width: int = 1280
    height: int = 720
    px_per_mm: float = 4.0
    distance_mm: float = 600.0
    tilt_x_deg: float = 0.0
    tilt_y_deg: float = 0.0
    roll_deg: float = 0.0
    center_mm: tuple[float, float] = (0.0, 40.0)
    dist: tuple[float, ...] = (0.0, 0.0, 0.0, 0.0, 0.0)
    marker_plane_y_mm: float = -18.0

    @property
    def focal_px(self) -> float:
        return self.px_per_mm * self.distance_mm

    def camera_matrix(self) -> np.ndarray:
        f = self.focal_px
        return np.array(
            [[f, 0, (self.width - 1) / 2], [0, f, (self.height - 1) / 2], [0, 0, 1]], float
        )

    def dist_coeffs(self) -> np.ndarray:
        d = np.zeros(5)
        d[: len(self.dist)] = self.dist
        return d

    def rotation(self) -> np.ndarray:
        """World-to-camera rotation."""
        r0 = np.array([[1.0, 0, 0], [0, 0, -1], [0, 1, 0]])
        ax, ay, az = (math.radians(v) for v in (self.tilt_x_deg, self.tilt_y_deg, self.roll_deg))
        rx = np.array(
            [[1, 0, 0], [0, math.cos(ax), -math.sin(ax)], [0, math.sin(ax), math.cos(ax)]]
        )
        ry = np.array(
            [[math.cos(ay), 0, math.sin(ay)], [0, 1, 0], [-math.sin(ay), 0, math.cos(ay)]]
        )
        rz = np.array(
            [[math.cos(az), -math.sin(az), 0], [math.sin(az), math.cos(az), 0], [0, 0, 1]]
        )
        return rz @ rx @ ry @ r0

    def pose(self) -> tuple[np.ndarray, np.ndarray]:
        r = self.rotation()
        target = np.array([self.center_mm[0], self.marker_plane_y_mm, self.center_mm[1]])
        c = target - self.distance_mm * r[2, :]
        return r, -r @ c

    @property
    def tilt_deg(self) -> float:
        """Angle between the optical axis and the plane normal."""
        return math.degrees(math.acos(abs(float(self.rotation()[2, 1]))))

    def project(self, pts_mm: np.ndarray, distort: bool = True) -> np.ndarray:
        """(N,3) world points -> (N,2) pixel coordinates (pixel centres at integers)."""
        r, t = self.pose()
        pc = np.asarray(pts_mm, float) @ r.T + t
        x = pc[:, 0] / pc[:, 2]
        y = pc[:, 1] / pc[:, 2]
        if distort and np.any(self.dist_coeffs() != 0):
            k1, k2, p1, p2, k3 = self.dist_coeffs()
            r2 = x * x + y * y
            radial = 1 + k1 * r2 + k2 * r2 * r2 + k3 * r2**3
            x, y = (
                x * radial + 2 * p1 * x * y + p2 * (r2 + 2 * x * x),
                y * radial + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y,
            )
        k = self.camera_matrix()
        return np.stack([k[0, 0] * x + k[0, 2], k[1, 1] * y + k[1, 2]], axis=1)

    def to_dict(self) -> dict:
        """The camera.json document (same schema as calibrate-camera writes)."""
        return {
            "image_size": [self.width, self.height],
            "camera_matrix": self.camera_matrix().tolist(),
            "dist_coeffs": self.dist_coeffs().tolist(),
            "rms_px": 0.0,
            "source": "synthetic CameraModel",
        }


@dataclass
class MarkerTruth:
    id: int
    corners_px: np.ndarray  # (4,2) TL, TR, BR, BL as ArUco orders them
    visible: bool


@dataclass
class FrameTruth:
    angle_deg: float  # magnitude of the top cover's rotation relative to the bottom cover
    signed_angle_deg: float  # counter-clockwise positive as the viewer sees the image
    bend_angle_deg: float  # signed toward +x (the render_frame input convention)
    curvature_per_mm: float | None
    px_per_mm: float
    marker_px: float
    tilt_deg: float
    base: MarkerTruth
    tip: MarkerTruth
    tip_mm: tuple[float, float, float]
    centerline_px: np.ndarray
    camera: CameraModel
    scene: Scene
    extras: dict = field(default_factory=dict)

    @property
    def tip_visible(self) -> bool:
        return self.tip.visible


# ----------------------------------------------------------------------------------------
# geometry


def arc_centerline(angle_deg: float, length_mm: float = 80.0, samples: int = 41) -> np.ndarray:
    """Constant-curvature centerline (samples,3), bending toward +x for angle_deg > 0."""
    u = np.linspace(0.0, length_mm, samples)
    beta = math.radians(angle_deg)
    if abs(beta) < 1e-9:
        return np.stack([np.zeros_like(u), np.zeros_like(u), u], axis=1)
    kappa = beta / length_mm
    return np.stack(
        [(1 - np.cos(kappa * u)) / kappa, np.zeros_like(u), np.sin(kappa * u) / kappa], 1
    )


def bending_plane_to_xz(cl: np.ndarray) -> tuple[np.ndarray, float]:
    """Turn a centerline about z so that it bends in the x-z plane (the camera's view).

    The bending direction (largest lateral offset from the base) goes to +x or -x, keeping
    the sign of its larger component: bending toward -y (say) is drawn toward -x.
    Returns (turned centerline, rotation in deg)."""
    lat = cl[:, :2] - cl[0, :2]
    i = int(np.argmax(np.linalg.norm(lat, axis=1)))
    r = float(np.linalg.norm(lat[i]))
    if r < 1e-6:
        return cl, 0.0
    ux, uy = lat[i] / r
    sign = math.copysign(1.0, ux if abs(ux) >= abs(uy) else uy)
    rot = math.atan2(0.0, sign) - math.atan2(uy, ux)
    c, s_ = math.cos(rot), math.sin(rot)
    out = cl.copy()
    out[:, 0] = cl[0, 0] + c * lat[:, 0] - s_ * lat[:, 1]
    out[:, 1] = cl[0, 1] + s_ * lat[:, 0] + c * lat[:, 1]
    return out, math.degrees(rot)


def _end_tangent(xz: np.ndarray) -> np.ndarray:
    """Second-order one-sided tangent at xz[0] (pointing along the curve)."""
    if len(xz) < 3:
        d = xz[1] - xz[0]
    else:
        h1 = np.linalg.norm(xz[1] - xz[0])
        h2 = np.linalg.norm(xz[2] - xz[1])
        # derivative of the quadratic through the three points at the first one
        d = (
            -(2 * h1 + h2) / (h1 * (h1 + h2)) * xz[0]
            + (h1 + h2) / (h1 * h2) * xz[1]
            - h1 / (h2 * (h1 + h2)) * xz[2]
        )
    return d / np.linalg.norm(d)


def _resample(
    cl: np.ndarray, samples: int, end_tangents=None
) -> tuple[np.ndarray, np.ndarray, float]:
    """Resample by arc length in the x-z plane; returns points (x,z), tangents, length."""
    xz = np.asarray(cl, float)[:, [0, 2]]
    seg = np.linalg.norm(np.diff(xz, axis=0), axis=1)
    # drop near-duplicate points (e.g. a tip node on top of the last ring's centroid): a
    # tiny last segment would decide the end tangent
    tol = 0.02 * float(np.median(seg)) if len(seg) else 0.0
    keep = [0]
    for i in range(1, len(xz)):
        if np.linalg.norm(xz[i] - xz[keep[-1]]) > max(tol, 1e-9):
            keep.append(i)
    if len(keep) > 1 and np.linalg.norm(xz[-1] - xz[keep[-1]]) > 0 and keep[-1] != len(xz) - 1:
        keep[-1] = len(xz) - 1  # keep the true tip as the last point
    xz = xz[keep]
    s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(xz, axis=0), axis=1))])
    total = float(s[-1])
    if total <= 0:
        raise ValueError("centerline has zero length")
    su = np.linspace(0, total, samples)
    pts = np.stack([np.interp(su, s, xz[:, 0]), np.interp(su, s, xz[:, 1])], axis=1)
    tan = np.gradient(pts, su, axis=0)
    tan /= np.linalg.norm(tan, axis=1, keepdims=True)
    # end tangents: the covers sit square to the tube's end segments
    if end_tangents is not None:
        tan[0], tan[-1] = end_tangents
    else:
        tan[0] = _end_tangent(xz)
        tan[-1] = -_end_tangent(xz[::-1])
    return pts, tan, total


def _frame_axes(t_xz: np.ndarray):
    """3D tangent T and in-plane normal N (T rotated by +90 deg about y: +z -> +x)."""
    tx, tz = t_xz[..., 0], t_xz[..., 1]
    z0 = np.zeros_like(tx)
    t3 = np.stack([tx, z0, tz], axis=-1)
    n3 = np.stack([tz, z0, -tx], axis=-1)
    return t3, n3


def _lattice_segments(scene: Scene, bend_sign: float) -> list[tuple[float, float, float, float]]:
    """Beams as (phi0, z0, phi1, z1) in hoop angle (rad) and undeformed axial mm."""
    m, n, r, length = scene.m, scene.n, scene.radius_mm, scene.length_mm
    w = 2 * math.pi * r / m
    cl = length / n
    g = min(2.0, cl / 3)
    segs = []
    for k in range(m):
        # PPR cells face the bending side (phi around 0 when bending toward +N)
        phi_c = (k + 0.5) * 2 * math.pi / m - math.pi  # cell centre hoop angle
        ppr = math.cos(phi_c) > 0 if bend_sign >= 0 else math.cos(phi_c) < 0
        if ppr:
            nodes = {
                "c1": (0, cl / 2 - g / 2),
                "c2": (w, cl / 2 - g / 2),
                "c3": (w, cl / 2 + g / 2),
                "c4": (0, cl / 2 + g / 2),
                "a1": (w / 2, g / 2),
                "a2": (w / 2, cl - g / 2),
                "b1": (w / 2, 0),
                "b2": (w / 2, cl),
            }
        else:
            nodes = {
                "c1": (0, g / 2),
                "c2": (w, g / 2),
                "c3": (w, cl - g / 2),
                "c4": (0, cl - g / 2),
                "a1": (w / 2, cl / 2 - g / 2),
                "a2": (w / 2, cl / 2 + g / 2),
                "b1": (w / 2, 0),
                "b2": (w / 2, cl),
            }
        beams = [("c1", "a1"), ("a1", "c2"), ("c4", "a2"), ("a2", "c3")]
        beams += [("b1", "a1"), ("a2", "b2"), ("c1", "c4")]
        for j in range(n):
            for a, b in beams:
                (sa, za), (sb, zb) = nodes[a], nodes[b]
                phi_a = (k * w + sa) / r - math.pi
                phi_b = (k * w + sb) / r - math.pi
                segs.append((phi_a, j * cl + za, phi_b, j * cl + zb))
    return segs


_LATTICE_CACHE: dict = {}


def _lattice(scene: Scene, bend_sign: float) -> np.ndarray:
    key = (scene.m, scene.n, scene.radius_mm, scene.length_mm, bend_sign >= 0)
    if key not in _LATTICE_CACHE:
        segs = np.array(_lattice_segments(scene, bend_sign))
        # subdivide each beam into 3 pieces so it follows the curved surface
        f = np.linspace(0, 1, 4)
        phi = segs[:, 0:1] + (segs[:, 2:3] - segs[:, 0:1]) * f
        z = segs[:, 1:2] + (segs[:, 3:4] - segs[:, 1:2]) * f
        # keep beams on the camera's half (sin(phi) < 0 is toward -y)
        vis = np.all(np.sin(phi) < 0.02, axis=1)
        _LATTICE_CACHE[key] = (phi[vis], z[vis])
    return _LATTICE_CACHE[key]


def _surface(pts, tan, total, scene, phi, z0):
    """World points of the tube surface at hoop angle phi and undeformed axial z0."""
    su = np.clip(z0 / scene.length_mm, 0, 1) * (len(pts) - 1)
    i0 = np.clip(np.floor(su).astype(int), 0, len(pts) - 2)
    fr = su - i0
    c = pts[i0] * (1 - fr)[..., None] + pts[i0 + 1] * fr[..., None]
    t = tan[i0] * (1 - fr)[..., None] + tan[i0 + 1] * fr[..., None]
    t /= np.linalg.norm(t, axis=-1, keepdims=True)
    _, n3 = _frame_axes(t)
    r = scene.radius_mm
    out = np.empty(c.shape[:-1] + (3,))
    out[..., 0] = c[..., 0] + r * np.cos(phi) * n3[..., 0]
    out[..., 1] = r * np.sin(phi)
    out[..., 2] = c[..., 1] + r * np.cos(phi) * n3[..., 2]
    return out


# ----------------------------------------------------------------------------------------
# drawing helpers

_SHIFT = 4
_SCALE = 1 << _SHIFT


def _fill(img, pts_px, colour):
    p = np.round(np.asarray(pts_px) * _SCALE).astype(np.int32)
    cv2.fillPoly(img, [p], colour, lineType=cv2.LINE_AA, shift=_SHIFT)


_TEXTURE_CACHE: dict = {}


def _plate_texture(scene: Scene, marker_id: int, grey: float, px_mod: int) -> np.ndarray:
    """Plate texture at about the output resolution (bilinear sampling then antialiases
    each module edge with its 50 % level exactly on the edge)."""
    key = (scene.dictionary, marker_id, scene.quiet_modules, int(grey), px_mod)
    if key not in _TEXTURE_CACHE:
        if len(_TEXTURE_CACHE) > 64:
            _TEXTURE_CACHE.clear()
        mods = marker_modules(scene.dictionary)
        mk = cv2.aruco.generateImageMarker(
            aruco_dictionary(scene.dictionary), marker_id, mods * px_mod, borderBits=1
        )
        q = int(round(scene.quiet_modules * px_mod))
        tex = cv2.copyMakeBorder(mk, q, q, q, q, cv2.BORDER_CONSTANT, value=255)
        tex = np.where(tex > 127, int(grey), 22).astype(np.uint8)
        _TEXTURE_CACHE[key] = tex
    return _TEXTURE_CACHE[key]


def _warp_onto(img, tex, quad_px):
    """Paint texture tex onto img so its outer corners land on quad_px (TL,TR,BR,BL)."""
    h, w = img.shape[:2]
    x0 = max(int(math.floor(quad_px[:, 0].min())) - 2, 0)
    y0 = max(int(math.floor(quad_px[:, 1].min())) - 2, 0)
    x1 = min(int(math.ceil(quad_px[:, 0].max())) + 3, w)
    y1 = min(int(math.ceil(quad_px[:, 1].max())) + 3, h)
    if x1 <= x0 or y1 <= y0:
        return
    ts = tex.shape[0]
    src = np.array([[-0.5, -0.5], [ts - 0.5, -0.5], [ts - 0.5, ts - 0.5], [-0.5, ts - 0.5]])
    dst = quad_px - np.array([x0, y0])
    hmat = cv2.getPerspectiveTransform(src.astype(np.float32), dst.astype(np.float32))
    size = (x1 - x0, y1 - y0)
    warped = cv2.warpPerspective(tex, hmat, size, flags=cv2.INTER_LINEAR, borderValue=0)
    cover = cv2.warpPerspective(
        np.full_like(tex, 255), hmat, size, flags=cv2.INTER_LINEAR, borderValue=0
    )
    roi = img[y0:y1, x0:x1]
    a = cover.astype(np.float32) * (1 / 255.0)
    if roi.ndim == 3:
        a = a[..., None]
        warped = warped[..., None]
    roi[...] = (roi * (1 - a) + warped * a + 0.5).astype(np.uint8)


_UNDIST_CACHE: dict = {}


def _distortion_maps(camera: CameraModel):
    """For each distorted pixel, its position in the ideal (undistorted) image."""
    key = (camera.width, camera.height, camera.focal_px, tuple(camera.dist_coeffs()))
    if key not in _UNDIST_CACHE:
        if len(_UNDIST_CACHE) > 8:
            _UNDIST_CACHE.clear()
        k = camera.camera_matrix()
        xs, ys = np.meshgrid(np.arange(camera.width, dtype=np.float64), np.arange(camera.height))
        pts = np.stack([xs.ravel(), ys.ravel()], axis=1).reshape(-1, 1, 2)
        crit = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 40, 1e-6)
        und = cv2.undistortPoints(pts, k, camera.dist_coeffs(), R=None, P=k, criteria=crit)
        und = und.reshape(camera.height, camera.width, 2).astype(np.float32)
        _UNDIST_CACHE[key] = (und[..., 0].copy(), und[..., 1].copy())
    return _UNDIST_CACHE[key]


_GRAD_CACHE: dict = {}
_NOISE_CACHE: dict = {}


def _noise_bank(h, w):
    """A cached field of unit Gaussian noise; frames take a random window of it."""
    key = (h, w)
    if key not in _NOISE_CACHE:
        if len(_NOISE_CACHE) > 4:
            _NOISE_CACHE.clear()
        _NOISE_CACHE[key] = np.random.default_rng(12345).standard_normal(
            (h + 64, w + 64), dtype=np.float32
        )
    return _NOISE_CACHE[key]


def _gain_map(h, w, strength, direction_rad):
    key = (h, w, round(strength, 3), round(direction_rad, 2))
    if key not in _GRAD_CACHE:
        if len(_GRAD_CACHE) > 16:
            _GRAD_CACHE.clear()
        xs = (np.arange(w, dtype=np.float32) - w / 2) / max(w, h)
        ys = (np.arange(h, dtype=np.float32) - h / 2) / max(w, h)
        g = (
            1.0
            - strength / 2
            + strength
            * (math.cos(direction_rad) * xs[None, :] + math.sin(direction_rad) * ys[:, None])
        )
        _GRAD_CACHE[key] = np.clip(g, 0.2, 1.5).astype(np.float32)
    return _GRAD_CACHE[key]


# ----------------------------------------------------------------------------------------


def render_frame(
    angle_deg: float = 0.0,
    centerline_mm: np.ndarray | None = None,
    camera: CameraModel | None = None,
    seed: int = 0,
    *,
    scene: Scene | None = None,
    noise: float = 2.0,
    blur_px: float = 0.0,
    motion_blur_px: float = 0.0,
    motion_angle_deg: float = 0.0,
    light_gradient: float = 0.25,
    occlude: str | None = None,
    markers: bool = True,
    actuator: bool = True,
    color: bool = True,
    mount_error_deg: float = 0.0,
) -> tuple[np.ndarray, FrameTruth]:
    """Render one frame; returns (image uint8 BGR or grey, FrameTruth).

    angle_deg: constant-curvature bend toward +x (ignored when centerline_mm is given).
    centerline_mm: (N,3) deformed centerline from the simulator, bottom cap at z = 0.
    occlude: None, "tip" (covers the whole tip marker), "tip-half", "tip-corner", "base".
    mount_error_deg: the tip marker is glued this much off square (a zero frame removes it).
    actuator=False renders the empty background (a background frame for silhouette).
    """
    camera = camera or CameraModel()
    scene = scene or Scene()
    rng = np.random.default_rng(seed)
    camera = dataclasses.replace(camera, marker_plane_y_mm=scene.marker_plane_y_mm)
    if centerline_mm is None:
        cl = arc_centerline(angle_deg, scene.length_mm)
        kappa = math.radians(angle_deg) / scene.length_mm
        b = math.radians(angle_deg)
        ends = (np.array([0.0, 1.0]), np.array([math.sin(b), math.cos(b)]))
    else:
        ends = None
        cl = np.asarray(centerline_mm, float)
        if cl.ndim != 2 or cl.shape[1] != 3 or len(cl) < 2:
            raise ValueError("centerline_mm must be an (N,3) array with N >= 2")
        cl, plane_rot = bending_plane_to_xz(cl)
        kappa = None
    pts, tan, total = _resample(cl, 48, ends)
    t_base, t_tip = tan[0], tan[-1]
    bend = math.atan2(t_tip[0], t_tip[1]) - math.atan2(t_base[0], t_base[1])
    bend = (bend + math.pi) % (2 * math.pi) - math.pi
    bend_deg = math.degrees(bend)
    w, h = camera.width, camera.height
    ideal = np.full((h, w), scene.background_grey, np.uint8)

    def proj(p):
        return camera.project(np.asarray(p).reshape(-1, 3), distort=False)

    y_m = scene.marker_plane_y_mm
    plate = scene.plate_mm
    cw = scene.cover_width_mm / 2
    covers = {}
    for end, (c_xz, t_xz, sgn) in {
        "base": (pts[0], t_base, -1.0),
        "tip": (pts[-1], t_tip, 1.0),
    }.items():
        t3, n3 = _frame_axes(t_xz)
        c3 = np.array([c_xz[0], 0.0, c_xz[1]])
        covers[end] = (c3, t3, n3, sgn)

    def local(end, a, b, y):
        c3, t3, n3, _ = covers[end][:4]
        p = c3 + a * n3 + b * t3
        p = np.array(p, float)
        p[1] = y
        return p

    # covers and plates ------------------------------------------------------------------
    plate_quads = {}
    marker_corners = {}
    for end in ("base", "tip"):
        sgn = covers[end][3]
        cov = [
            local(end, a, sgn * b, -cw)
            for a, b in ((-cw, 0), (cw, 0), (cw, scene.cover_mm), (-cw, scene.cover_mm))
        ]
        covers[end] = covers[end] + (proj(np.array(cov)),)
        # plate: centred on the axis, beyond the cover; texture "up" along +T
        c3, t3, n3, _ = covers[end][:4]
        b0 = scene.cover_mm + plate / 2  # plate centre distance from the tube end
        bc = sgn * b0
        rot = math.radians(mount_error_deg) if end == "tip" else 0.0
        cr, sr = math.cos(rot), math.sin(rot)

        def pl(a, b, bc=bc, end=end, cr=cr, sr=sr):
            # (a right, b up) in the plate, rotated by the mounting error
            return local(end, a * cr - b * sr, bc + a * sr + b * cr, y_m)

        hp, hm = plate / 2, scene.marker_mm / 2
        plate_quads[end] = proj(np.array([pl(-hp, hp), pl(hp, hp), pl(hp, -hp), pl(-hp, -hp)]))
        mk3 = np.array([pl(-hm, hm), pl(hm, hm), pl(hm, -hm), pl(-hm, -hm)])
        marker_corners[end] = camera.project(mk3, distort=True)

    if actuator:
        # tube: shaded bands across the visible half, then the lattice
        nb = 10
        zs = np.linspace(0, scene.length_mm, len(pts))
        # the tube ends run a little way into the covers (as in a real cap), so that the
        # covers' edges, not the perspective of the tube's end rings, bound it
        t3_0, _ = _frame_axes(tan[0])
        t3_1, _ = _frame_axes(tan[-1])
        tuck = 0.5 * scene.cover_mm

        def extend(e):
            return np.concatenate([e[:1] - tuck * t3_0, e, e[-1:] + tuck * t3_1])

        for i in range(nb):
            pa = -math.pi + math.pi * i / nb
            pb = -math.pi + math.pi * (i + 1) / nb
            ea = extend(_surface(pts, tan, total, scene, np.full(len(zs), pa), zs))
            eb = extend(_surface(pts, tan, total, scene, np.full(len(zs), pb), zs))
            poly = proj(np.concatenate([ea, eb[::-1]]))
            shade = 0.86 + 0.14 * math.sin(math.pi * (i + 0.5) / nb)
            _fill(ideal, poly, int(scene.tube_grey * shade))
        phi, z0 = _lattice(scene, bend if abs(bend) > 1e-6 else 1.0)
        lat = _surface(pts, tan, total, scene, phi, z0)
        lp = proj(lat.reshape(-1, 3)).reshape(lat.shape[0], lat.shape[1], 2)
        thick = max(1, int(round(1.1 * camera.px_per_mm)))
        cv2.polylines(
            ideal,
            list(np.round(lp * _SCALE).astype(np.int32)),
            False,
            int(scene.beam_grey),
            thickness=thick,
            lineType=cv2.LINE_AA,
            shift=_SHIFT,
        )
        for end in ("base", "tip"):
            _fill(ideal, covers[end][4], int(scene.cover_grey))
        if markers:
            for end, mid in (("base", scene.base_id), ("tip", scene.tip_id)):
                q = plate_quads[end]
                mod_px = np.linalg.norm(q - np.roll(q, 1, 0), axis=1).max() / (
                    scene.plate_mm / scene.marker_mm * marker_modules(scene.dictionary)
                )
                tex = _plate_texture(scene, mid, 236, max(2, int(math.ceil(mod_px))))
                _warp_onto(ideal, tex, plate_quads[end])
    # occlusion -----------------------------------------------------------------------------
    tip_visible = bool(markers and actuator)
    base_visible = bool(markers and actuator)
    if occlude:
        which = "tip" if occlude.startswith("tip") else "base"
        q = plate_quads[which]
        if occlude in ("tip", "base"):
            poly = q.mean(0) + 1.15 * (q - q.mean(0))
        elif occlude.endswith("half"):
            poly = np.array([q[0], (q[0] + q[1]) / 2, (q[3] + q[2]) / 2, q[3]])
            poly = poly.mean(0) + 1.1 * (poly - poly.mean(0))
        elif occlude.endswith("corner"):
            c = q[1]
            poly = np.array([c + (q[0] - c) * 0.45, c, c + (q[2] - c) * 0.45])
            poly = poly.mean(0) + 1.3 * (poly - poly.mean(0))
        else:
            raise ValueError(f"unknown occlusion {occlude!r}")
        _fill(ideal, poly, int(rng.uniform(90, 200)))
        if which == "tip":
            tip_visible = False
        else:
            base_visible = False

    # camera effects ----------------------------------------------------------------------
    img = _lens_and_blur(ideal, camera, blur_px)
    if motion_blur_px > 1:
        k = int(math.ceil(motion_blur_px)) | 1
        ker = np.zeros((k, k), np.float32)
        c = (k - 1) / 2
        dx, dy = math.cos(math.radians(motion_angle_deg)), math.sin(math.radians(motion_angle_deg))
        cv2.line(
            ker,
            (int(round((c - dx * c) * 16)), int(round((c - dy * c) * 16))),
            (int(round((c + dx * c) * 16)), int(round((c + dy * c) * 16))),
            1.0,
            1,
            cv2.LINE_AA,
            4,
        )
        img = cv2.filter2D(img, -1, ker / ker.sum())
    if light_gradient > 0:
        direction = math.pi / 8 * int(rng.integers(0, 16))
        img = cv2.multiply(img, _gain_map(h, w, light_gradient, direction), dtype=cv2.CV_8U)
    if noise > 0:
        img = _add_noise(img, rng, noise)
    if color:
        img = cv2.merge(
            [img, cv2.convertScaleAbs(img, alpha=0.97), cv2.convertScaleAbs(img, alpha=0.93)]
        )

    # ground truth ------------------------------------------------------------------------
    inside = lambda c: bool(np.all((c >= 0) & (c <= np.array([w - 1, h - 1]))))  # noqa: E731
    tip_visible = tip_visible and inside(marker_corners["tip"])
    base_visible = base_visible and inside(marker_corners["base"])
    cl3 = np.stack([pts[:, 0], np.zeros(len(pts)), pts[:, 1]], axis=1)
    side = np.linalg.norm(
        np.diff(np.vstack([marker_corners["tip"], marker_corners["tip"][:1]]), axis=0), axis=1
    )
    signed = -bend_deg
    truth = FrameTruth(
        angle_deg=abs(bend_deg),
        signed_angle_deg=signed,
        bend_angle_deg=bend_deg,
        curvature_per_mm=kappa,
        px_per_mm=camera.px_per_mm,
        marker_px=float(side.mean()),
        tilt_deg=camera.tilt_deg,
        base=MarkerTruth(scene.base_id, marker_corners["base"], base_visible),
        tip=MarkerTruth(scene.tip_id, marker_corners["tip"], tip_visible),
        tip_mm=(float(pts[-1, 0]), 0.0, float(pts[-1, 1])),
        centerline_px=camera.project(cl3),
        camera=camera,
        scene=scene,
        extras={
            "mount_error_deg": mount_error_deg,
            "plane_rotation_deg": plane_rot if centerline_mm is not None else 0.0,
        },
    )
    return img, truth


def fit_camera(
    scene: Scene,
    width: int,
    height: int,
    max_angle_deg: float = 90.0,
    margin: float = 0.9,
    **kw,
) -> CameraModel:
    """A square-on camera whose px/mm frames the scene for bends in [0, max_angle_deg]."""
    xs, zs = [], []
    for a in np.linspace(0, max_angle_deg, 7):
        pts, tan, _ = _resample(arc_centerline(a, scene.length_mm), 24)
        ext = scene.cover_mm + scene.plate_mm
        for c, t, sg in ((pts[0], tan[0], -1), (pts[-1], tan[-1], 1)):
            nrm = np.array([t[1], -t[0]])
            for a_ in (-1, 1):
                for b_ in (0, ext):
                    p = c + a_ * max(scene.plate_mm, scene.cover_width_mm) / 2 * nrm + sg * b_ * t
                    xs.append(p[0])
                    zs.append(p[1])
        xs += list(pts[:, 0] + scene.radius_mm) + list(pts[:, 0] - scene.radius_mm)
        zs += list(pts[:, 1])
    x0, x1, z0, z1 = min(xs), max(xs), min(zs), max(zs)
    ppm = margin * min(width / (x1 - x0), height / (z1 - z0))
    return CameraModel(
        width=width,
        height=height,
        px_per_mm=ppm,
        center_mm=((x0 + x1) / 2, (z0 + z1) / 2),
        **kw,
    )


# ----------------------------------------------------------------------------------------
# calibration boards


def board_pose(rng: np.random.Generator, camera: CameraModel, board_mm: tuple[float, float]):
    """A random, well-spread pose (rvec, tvec in mm) of a board seen by camera."""
    rx, ry, rz = rng.uniform(-35, 35), rng.uniform(-35, 35), rng.uniform(-20, 20)
    rot = (
        cv2.Rodrigues(np.array([math.radians(rx), 0, 0]))[0]
        @ cv2.Rodrigues(np.array([0, math.radians(ry), 0]))[0]
        @ cv2.Rodrigues(np.array([0, 0, math.radians(rz)]))[0]
    )
    f = camera.focal_px
    fill = rng.uniform(0.45, 0.75)
    z = f * board_mm[0] / (fill * camera.width)
    # aim the board centre somewhere in the central 60 % of the image
    u = rng.uniform(0.2, 0.8) * camera.width
    v = rng.uniform(0.2, 0.8) * camera.height
    k = camera.camera_matrix()
    ray = np.array([(u - k[0, 2]) / f, (v - k[1, 2]) / f, 1.0])
    centre = ray * z
    t = centre - rot @ np.array([board_mm[0] / 2, board_mm[1] / 2, 0.0])
    return cv2.Rodrigues(rot)[0].ravel(), t


def render_board(
    board,
    camera: CameraModel,
    rvec,
    tvec,
    seed: int = 0,
    noise: float = 2.0,
    blur_px: float = 0.6,
    px_per_square: int = 60,
) -> np.ndarray:
    """Grey image of an OpenCV calibration board (a cv2.aruco.CharucoBoard, or
    ("chessboard", (cols, rows), square_mm)) at pose rvec/tvec (board frame, mm)."""
    if isinstance(board, tuple) and board[0] == "chessboard":
        cols, rows = board[1]
        sq = float(board[2])
        tex = np.kron(
            (np.indices((rows, cols)).sum(0) % 2 == 0).astype(np.uint8) * 255,
            np.ones((px_per_square, px_per_square), np.uint8),
        )
        size_mm = (cols * sq, rows * sq)
    else:
        cols, rows = board.getChessboardSize()
        sq = float(board.getSquareLength())
        tex = board.generateImage((cols * px_per_square, rows * px_per_square), marginSize=0)
        size_mm = (cols * sq, rows * sq)
    tex = cv2.copyMakeBorder(tex, 40, 40, 40, 40, cv2.BORDER_CONSTANT, value=255)
    th, tw = tex.shape
    s = size_mm[0] / (cols * px_per_square)
    # texture pixel (u, v) -> board mm ((u - 40 + 0.5) s, (v - 40 + 0.5) s)
    smat = np.array([[s, 0, (0.5 - 40) * s], [0, s, (0.5 - 40) * s], [0, 0, 1]])
    rot = cv2.Rodrigues(np.asarray(rvec, float))[0]
    k = camera.camera_matrix()
    hmat = k @ np.column_stack([rot[:, 0], rot[:, 1], np.asarray(tvec, float)]) @ smat
    ideal = np.full((camera.height, camera.width), 90, np.uint8)
    warped = cv2.warpPerspective(tex, hmat, (camera.width, camera.height), flags=cv2.INTER_LINEAR)
    cover = cv2.warpPerspective(
        np.full((th, tw), 255, np.uint8), hmat, (camera.width, camera.height)
    )
    ideal = np.where(cover > 127, warped, ideal).astype(np.uint8)
    img = _lens_and_blur(ideal, camera, blur_px)
    if noise > 0:
        img = _add_noise(img, np.random.default_rng(seed), noise)
    return img


def _lens_and_blur(img: np.ndarray, camera, blur_px: float) -> np.ndarray:
    """The lens: distortion (when the camera has any), then optical blur."""
    if np.any(camera.dist_coeffs() != 0):
        mx, my = _distortion_maps(camera)
        img = cv2.remap(img, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
    if blur_px > 0:
        img = cv2.GaussianBlur(img, (0, 0), blur_px)
    return img


def _add_noise(img: np.ndarray, rng, noise: float) -> np.ndarray:
    """Sensor noise of `noise` grey levels, cut from a precomputed bank at a random offset."""
    h, w = img.shape[:2]
    bank = _noise_bank(h, w)
    oy, ox = (int(v) for v in rng.integers(0, 64, 2))
    nz = (bank[oy : oy + h, ox : ox + w] * float(noise)).astype(np.int16)
    return cv2.add(img, nz, dtype=cv2.CV_8U)
