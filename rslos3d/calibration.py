"""Stage: does the camera agree with the robot? Model residuals, and the camera-mount correction by ICP.

For each frame the robot's visual meshes, posed by FK, are put into the frame's *nominal*
camera frame (the one the camera file's ``T_link_camera`` gives). A miscalibration is one rigid
``T_nominal_true`` (written ``C``) shared by every frame: a measured point ``p`` (true camera
frame) lies on the model at ``C @ p``. ``estimate_correction`` finds ``C`` by point-to-plane ICP
over all frames at once (closest points on each frame's posed mesh, Open3D RaycastingScene),
with a shrinking gate and Tukey weights, so the table, the held object and depth noise near the
arm do not pull it. The corrected mount is ``T_link_camera @ C``.

``frame_residuals`` measures one frame under a given correction: the model's rendered depth
against the measured depth inside the model silhouette, the silhouette's IoU with the measured
robot pixels, and the boundary distance between them. ``link_origin_residuals`` is the
model-free check (depth at projected link origins), usable without meshes.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import cv2
import numpy as np

from .camera import Camera
from .errors import check_number
from .geometry import back_project, in_image, pixel_rays, project
from .robot_render import RobotMesh, RobotRender, cast_robot, posed_vertices, robot_scene
from .transforms import T_from_twist, inv_T, rotation_angle_deg


@dataclass(frozen=True)
class CalibConfig:
    """Thresholds and ICP settings of the calibration check (lengths in metres, angles in degrees)."""

    max_translation_mm: float = 5.0
    """The check fails when the estimated correction moves the camera more than this."""
    max_rotation_deg: float = 0.5
    """... or turns it more than this (at 1 m, 0.5 deg moves a point 8.7 mm)."""
    min_silhouette_iou: float = 0.7
    """... or the model's silhouette overlaps the measured robot pixels less than this (mean over frames)."""
    icp_iterations: int = 30
    """Gauss-Newton iterations of the joint ICP from the nominal camera."""
    refine_iterations: int = 10
    """... and at most this many in each later round (from the previous round's estimate, at the final gate)."""
    gate_start_m: float = 0.06
    """Measured points farther than this from the posed model are not matched in the first iteration
    (above the 2-3 cm / 2-3 deg errors the check must recover)..."""
    gate_end_m: float = 0.015
    """... shrinking geometrically to this in the last one (a few times the depth noise at 1 m)."""
    tukey_c: float = 4.685
    """Tukey biweight constant, in units of the residuals' robust scale (1.4826 x MAD): 95 % efficiency."""
    max_points_per_frame: int = 3000
    """Measured points per frame used by the ICP (evenly subsampled)."""
    residual_band_m: float = 0.05
    """A measured depth within this of the model's rendered depth counts in the depth residual
    (farther: something else in front of or behind the robot)."""
    robot_match_m: float = 0.02
    """A measured pixel is a robot pixel (for the silhouette IoU) when its depth is within this of the model's."""
    fit_depth_scale: bool = True
    """Fit a depth scale with the pose: a stereo camera's depth is often off by a percent, which a pose
    alone would absorb as centimetres of translation along the view."""
    silhouette_weight: float = 1.0
    """Weight of the silhouette term against the depth term, each whitened by its own robust scale; 0: depth only.
    The term pulls the model's outline onto the outline of the frame's measured robot pixels
    (``CalibFrame.foreground``): it sees lateral errors the depth alone confuses with stereo depth bias."""
    outline_rounds: int = 2
    """Rounds of (segment the measured robot, estimate): later rounds segment where the corrected camera puts the
    arm."""
    border_px: int = 2
    """Model outline pixels this close to the image border are not matched (the measured outline is cut there)."""
    convergence_step_mm: float = 0.01
    """The ICP stops once an iteration moves the camera less than this (and turns it less than 1e-4 rad)."""
    apply_min_iou_gain: float = 0.005
    """``collect --calibrate auto`` applies a failing check's correction only when it raises the silhouette IoU of
    frames it was *not* fitted to (two folds, each corrected by the other's estimate) by at least this, mean over
    frames: a correction fitted to a few frames always fits them better, and on the held-back real robot the
    check's 16 mm / 0.39 deg lowered the robot IoU from 0.886 to 0.857."""
    apply_min_improved_share: float = 0.5
    """... and it improves at least this share of those frames (one frame's gain does not decide)."""
    apply_min_frames: int = 4
    """... and the check has at least this many frames (two folds of two): fewer cannot test a correction."""

    def __post_init__(self) -> None:
        for name in ("max_translation_mm", "max_rotation_deg", "silhouette_weight", "convergence_step_mm"):
            check_number(self, name, getattr(self, name), 0)
        for name in ("gate_end_m", "tukey_c", "residual_band_m", "robot_match_m"):
            check_number(self, name, getattr(self, name), 0, low_open=True)
        check_number(self, "gate_start_m", self.gate_start_m, self.gate_end_m)  # the gate shrinks from start to end
        check_number(self, "min_silhouette_iou", self.min_silhouette_iou, 0, 1)
        for name in ("icp_iterations", "refine_iterations", "max_points_per_frame", "outline_rounds"):
            check_number(self, name, getattr(self, name), 1, integer=True)
        check_number(self, "border_px", self.border_px, 0, integer=True)
        check_number(self, "apply_min_iou_gain", self.apply_min_iou_gain, -1, 1)
        check_number(self, "apply_min_improved_share", self.apply_min_improved_share, 0, 1)
        check_number(self, "apply_min_frames", self.apply_min_frames, 2, integer=True)


@dataclass(frozen=True, eq=False)
class CalibFrame:
    """One frame for the check.

    Attributes:
        key: ``sweep/id``; depth_m: (H, W) float32 z-depth, NaN = no reading; camera: its camera.
        T_camera_link: link -> nominal camera frame, (4, 4) per link of ``RobotMesh.links`` (FK and the camera file).
    """

    key: str
    depth_m: np.ndarray
    camera: Camera
    T_camera_link: dict[str, np.ndarray]
    foreground: np.ndarray | None = None
    """(H, W) bool measured robot pixels (the kinematic foreground), whose outline the silhouette term matches;
    None: the depth term alone."""


@dataclass(frozen=True)
class Correction:
    """``T_nominal_true`` (4, 4): maps true camera-frame points into the nominal camera frame.

    translation_mm / rotation_deg: its size; per_frame: each frame's own estimate (for the spread);
    points: measured points matched in the last iteration; iterations: run.
    """

    T_nominal_true: np.ndarray
    translation_mm: float
    rotation_deg: float
    per_frame: tuple[np.ndarray, ...]
    points: int
    iterations: int
    depth_scale: float = 1.0
    """The depth scale fitted with it (``fit_depth_scale``): measured depth x this matches the model."""

    def spread(self) -> tuple[float, float]:
        """(translation mm, rotation deg): the standard deviation over frames of each frame's own estimate
        about the joint one, divided by sqrt(frames) — the uncertainty of the joint estimate."""
        if len(self.per_frame) < 2:
            return float("nan"), float("nan")
        offsets = [inv_T(self.T_nominal_true) @ T for T in self.per_frame]
        t = np.array([1000 * np.linalg.norm(T[:3, 3]) for T in offsets])
        r = np.array([rotation_angle_deg(T) for T in offsets])
        n = np.sqrt(len(offsets))
        return float(np.sqrt(np.mean(t ** 2)) / n), float(np.sqrt(np.mean(r ** 2)) / n)


THIN_FACTOR = 2
"""Readings near the posed model are thinned evenly to this many times ``max_points_per_frame`` before their
closest model points are looked up (the gate then keeps about the limit)."""

MAX_NEAR_PX = 100
"""Cap of the band (px) around the model's silhouette whose readings are matched (the gate at the model's nearest
depth)."""


PER_FRAME_ITERATIONS = 5
"""Gauss-Newton iterations of each frame's own estimate (started at the joint one, so few are needed)."""


@dataclass(frozen=True, eq=False)
class _FrameData:
    """What the ICP holds per frame: the posed model to match points on, the thinned readings, and the
    measured outline's signed distance (px, + outside the measured robot; its (H, W, 2) gradient d/du, d/dv)."""

    frame: CalibFrame
    scene: object
    """The posed model (``robot_scene``) in the frame's nominal camera frame: closest points, and renders from C."""
    vertices: np.ndarray
    """(V, 3) float32 its vertices (nominal camera frame)."""
    pixels: np.ndarray
    """(N,) flat pixel index of every valid reading."""
    points: np.ndarray
    """(N, 3) float64 m: their back-projected points (true camera frame, unscaled)."""
    outline_sdf_px: np.ndarray | None
    outline_grad: np.ndarray | None


def _signed_distance_px(mask: np.ndarray) -> np.ndarray:
    """(H, W) float32 signed distance (px) of each pixel centre to the outline of ``mask``: + outside, - inside."""
    inside = cv2.distanceTransform(mask.astype(np.uint8), cv2.DIST_L2, cv2.DIST_MASK_PRECISE)
    outside = cv2.distanceTransform((~mask).astype(np.uint8), cv2.DIST_L2, cv2.DIST_MASK_PRECISE)
    return np.where(mask, 0.5 - inside, outside - 0.5).astype(np.float32)


def _frame_data(frame: CalibFrame, mesh: RobotMesh, config: CalibConfig) -> _FrameData:
    sdf = grad = None
    if frame.foreground is not None and frame.foreground.any() and config.silhouette_weight > 0:
        sdf = _signed_distance_px(frame.foreground)
        grad = np.stack(np.gradient(sdf)[::-1], axis=-1)  # (d/du, d/dv)
    points = back_project(frame.depth_m, frame.camera).reshape(-1, 3)
    pixels = np.flatnonzero(np.all(np.isfinite(points), axis=1))
    vertices = posed_vertices(mesh, frame.T_camera_link)
    return _FrameData(frame, robot_scene(mesh, vertices), vertices, pixels, points[pixels].astype(np.float64), sdf,
                      grad)


def estimate_correction(frames: list[CalibFrame], mesh: RobotMesh, config: CalibConfig = CalibConfig(),
                        initial: Correction | None = None, per_frame: bool = True) -> Correction:
    """The joint ``T_nominal_true`` of ``frames`` by robust point-to-plane ICP (plus the silhouette term where a
    frame has its measured robot pixels), and (``per_frame``) each frame's own estimate.

    From the nominal camera with the gate shrinking from ``gate_start_m``; from ``initial`` (and its depth
    scale), when given, at the final gate ``gate_end_m``.
    """
    data = [_frame_data(f, mesh, config) for f in frames]
    C, used, run, scale, gate_start = np.eye(4), 0, 0, 1.0, config.gate_start_m
    if initial is not None:
        C, scale, gate_start = initial.T_nominal_true.copy(), initial.depth_scale, config.gate_end_m
    iterations = config.icp_iterations if initial is None else config.refine_iterations
    for it in range(iterations):
        run = it + 1
        gate = gate_start * (config.gate_end_m / gate_start) ** (it / max(iterations - 1, 1))
        xi, used = _icp_step(data, mesh, C, gate, config, scale)
        if xi is None:
            break
        C = T_from_twist(xi[:6]) @ C
        if config.fit_depth_scale:
            scale *= float(np.exp(xi[6]))
        if gate <= config.gate_end_m * 1.01 and 1000 * np.linalg.norm(xi[3:6]) < config.convergence_step_mm \
                and np.linalg.norm(xi[:3]) < 1e-4:
            break
    # Each frame alone, from the joint estimate, at the final gate: their spread is the uncertainty.
    estimates = []
    alone = replace(config, fit_depth_scale=False)
    for one in data if per_frame else []:
        C_i = C
        for _ in range(PER_FRAME_ITERATIONS):
            xi, _ = _icp_step([one], mesh, C_i, config.gate_end_m, alone, scale)
            if xi is None:
                break
            C_i = T_from_twist(xi[:6]) @ C_i
        estimates.append(C_i)
    return Correction(C, 1000 * float(np.linalg.norm(C[:3, 3])), rotation_angle_deg(C), tuple(estimates), used, run,
                      scale)


def _depth_rows(one: _FrameData, render: RobotRender, C: np.ndarray, gate_m: float, config: CalibConfig, scale: float):
    """Point-to-plane rows of one frame: for a reading q = C (scale p) with closest model point c and normal n,
    the residual n . (q - c) changes by (q x n) . omega + n . t (+ n . (q - t) d log scale). Only readings in
    a band of the gate's size around the model's silhouette (``render``, where ``C`` puts it) are looked up."""
    import open3d as o3d

    if not render.mask.any():
        return np.zeros((0, 7)), np.zeros(0)
    camera = one.frame.camera
    band_px = int(min(MAX_NEAR_PX, np.ceil(gate_m * max(camera.fx, camera.fy) / np.nanmin(render.depth_m))))
    near_model = cv2.dilate(render.mask.astype(np.uint8), np.ones((2 * band_px + 1, 2 * band_px + 1), np.uint8))
    chosen = np.flatnonzero(near_model.ravel()[one.pixels])
    chosen = chosen[::max(1, len(chosen) // (THIN_FACTOR * config.max_points_per_frame))]
    if len(chosen) == 0:
        return np.zeros((0, 7)), np.zeros(0)
    q = scale * one.points[chosen] @ C[:3, :3].T + C[:3, 3]
    closest = one.scene.compute_closest_points(o3d.core.Tensor(q.astype(np.float32)))
    c = closest["points"].numpy().astype(np.float64)
    n = closest["primitive_normals"].numpy().astype(np.float64)
    near = np.flatnonzero(np.linalg.norm(q - c, axis=1) < gate_m)
    near = (near[np.linspace(0, len(near) - 1, min(len(near), config.max_points_per_frame)).astype(int)] if len(near)
            else near)
    q, c, n = q[near], c[near], n[near]
    row = [np.cross(q, n), n, np.einsum("ij,ij->i", n, q - C[:3, 3])[:, None]]
    return np.hstack(row), -np.einsum("ij,ij->i", n, q - c)


def _silhouette_rows(one: _FrameData, render: RobotRender, C: np.ndarray, gate_m: float, config: CalibConfig):
    """Outline rows of one frame, in metres at the outline's depth: the model (``render``, where the camera ``C``
    puts it) has outline pixels u whose measured signed distance should be zero; moving the camera by the
    twist moves each outline point p = C^-1 X by -R^T (omega x X + t), and u with it.
    """
    frame, camera = one.frame, one.frame.camera
    outline = _outline(render.mask)
    b = config.border_px
    outline[:b], outline[-b:], outline[:, :b], outline[:, -b:] = False, False, False, False
    outline &= ~(frame.depth_m < render.depth_m - config.residual_band_m)  # hidden behind something measured
    v, u = np.nonzero(outline)
    if len(v) == 0:
        return np.zeros((0, 7)), np.zeros(0)
    z = render.depth_m[v, u].astype(np.float64)
    p = z[:, None] * pixel_rays(camera)[v, u].astype(np.float64)
    f_m = z / (0.5 * (camera.fx + camera.fy))  # metres per pixel at the outline
    r = (one.outline_sdf_px[v, u] + 0.5) * f_m  # an outline pixel lies half a pixel inside the edge: sdf -0.5
    keep = np.abs(r) < gate_m
    p, z, f_m, r, g = p[keep], z[keep], f_m[keep], r[keep], one.outline_grad[v[keep], u[keep]]
    X = p @ C[:3, :3].T + C[:3, 3]
    # d u / d p (pinhole) and d p / d (omega, t).
    du = np.stack([g[:, 0] * camera.fx / z, g[:, 1] * camera.fy / z,
                   -(g[:, 0] * camera.fx * p[:, 0] + g[:, 1] * camera.fy * p[:, 1]) / z ** 2], axis=1)
    w = du @ C[:3, :3].T  # R du: dr = -w . (omega x X + t) = -(X x w) . omega - w . t
    rows = np.hstack([-np.cross(X, w), -w, np.zeros((len(r), 1))]) * f_m[:, None]
    return rows, -r


def _tukey_whitened(A: np.ndarray, b: np.ndarray, config: CalibConfig) -> tuple[np.ndarray, np.ndarray]:
    """Rows and right-hand side weighted by the Tukey biweight and divided by the residuals' robust scale."""
    sigma = max(1.4826 * np.median(np.abs(b - np.median(b))), 1e-4)
    u = b / (config.tukey_c * sigma)
    w = np.sqrt(np.where(np.abs(u) < 1, (1 - u ** 2) ** 2, 0.0)) / sigma
    return A * w[:, None], b * w


def _icp_step(data: list[_FrameData], mesh: RobotMesh, C: np.ndarray, gate_m: float, config: CalibConfig,
              scale: float = 1.0) -> tuple[np.ndarray | None, int]:
    """One robust Gauss-Newton step over ``data``: the twist (rx, ry, rz, tx, ty, tz[, d log scale]) to apply
    on the left of ``C``; the depth and silhouette terms each whitened by their own robust scale."""
    renders = [cast_robot(mesh, one.scene, one.vertices, C, one.frame.camera) for one in data]
    depth = [_depth_rows(one, render, C, gate_m, config, scale) for one, render in zip(data, renders)]
    A, b = np.concatenate([a for a, _ in depth]), np.concatenate([r for _, r in depth])
    if len(b) < 7:
        return None, len(b)
    A, b = _tukey_whitened(A, b, config)
    outlines = [_silhouette_rows(one, render, C, gate_m, config) for one, render in zip(data, renders)
                if one.outline_sdf_px is not None]
    if outlines and sum(len(r) for _, r in outlines) >= 7:
        A_s, b_s = _tukey_whitened(np.concatenate([a for a, _ in outlines]), np.concatenate([r for _, r in outlines]),
                                   config)
        weight = np.sqrt(config.silhouette_weight)
        A, b = np.vstack([A, weight * A_s]), np.concatenate([b, weight * b_s])
    if not config.fit_depth_scale:
        A = A[:, :6]
    xi = np.linalg.lstsq(A, b, rcond=None)[0]
    return xi, sum(len(r) for _, r in depth)


@dataclass(frozen=True)
class FrameResiduals:
    """One frame measured against the model under a correction.

    depth_residual_mm: median |measured - rendered| z-depth inside the model silhouette where they
    are within ``residual_band_m``; silhouette_iou: model silhouette vs measured robot pixels
    (model pixels whose reading is within ``robot_match_m``, grown over the measured robot's
    connected surface is not attempted: pixels only); boundary_px: mean distance from the
    model silhouette's outline to the nearest outline of the matched pixels; model_px: silhouette size.
    """

    depth_residual_mm: float
    silhouette_iou: float
    boundary_px: float
    model_px: int


def render_in_nominal(mesh: RobotMesh, frame: CalibFrame, T_nominal_true: np.ndarray):
    """The robot rendered into the frame's *true* camera when the nominal one is corrected by ``T_nominal_true``."""
    # The nominal camera frame plays the base; the true camera sits at T_nominal_true in it.
    vertices = posed_vertices(mesh, frame.T_camera_link)
    return cast_robot(mesh, robot_scene(mesh, vertices), vertices, T_nominal_true, frame.camera)


def frame_residuals(mesh: RobotMesh, frame: CalibFrame, T_nominal_true: np.ndarray, foreground: np.ndarray | None,
                    config: CalibConfig = CalibConfig(), render: RobotRender | None = None) -> FrameResiduals:
    """Residuals of ``frame`` with the camera corrected by ``T_nominal_true``; ``foreground`` (H, W) bool, the
    measured robot pixels (the kinematic foreground), or None to use the readings near the model; ``render``:
    ``render_in_nominal`` of the same, when already made."""
    render = render if render is not None else render_in_nominal(mesh, frame, T_nominal_true)
    model = render.mask
    depth = frame.depth_m
    diff = depth - render.depth_m
    close = model & np.isfinite(diff) & (np.abs(diff) < config.residual_band_m)
    residual = float(1000 * np.median(np.abs(diff[close]))) if close.any() else float("nan")
    measured = (foreground if foreground is not None
                else (model & (np.abs(np.nan_to_num(diff, nan=1.0)) < config.robot_match_m)))
    union = (model | measured).sum()
    iou = float((model & measured).sum() / union) if union else float("nan")
    return FrameResiduals(residual, iou, _boundary_distance_px(model, measured), int(model.sum()))


def _boundary_distance_px(a: np.ndarray, b: np.ndarray) -> float:
    """Mean distance (px) from the outline of mask ``a`` to the outline of mask ``b``."""
    if not a.any() or not b.any():
        return float("nan")
    distance = cv2.distanceTransform((~_outline(b)).astype(np.uint8), cv2.DIST_L2, 3)
    return float(distance[_outline(a)].mean())


def _outline(mask: np.ndarray) -> np.ndarray:
    """(H, W) bool: the pixels of ``mask`` with a 8-neighbour outside it."""
    return mask & ~cv2.erode(mask.astype(np.uint8), np.ones((3, 3), np.uint8)).astype(bool)


def link_origin_residuals(depth_m: np.ndarray, origins_camera: np.ndarray, camera: Camera) -> np.ndarray:
    """(L,) measured depth minus each link origin's z (m), NaN where it projects outside or has no reading.

    A link origin lies inside the link, so a calibrated camera reads a little *nearer* (negative,
    about a link radius); a positive residual of centimetres means the camera sees past the link.
    """
    uv, z = project(np.asarray(origins_camera, dtype=np.float64), camera)
    inside = in_image(uv, camera) & (z > 0)
    out = np.full(len(z), np.nan)
    u, v = np.rint(uv[inside]).astype(int).T
    out[inside] = depth_m[v, u] - z[inside]
    return out
