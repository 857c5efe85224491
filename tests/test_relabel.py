"""Pass 2 (``relabel``): a box held in known poses, seen by a camera, relabelled from its model against the truth.

The scene is ray cast exactly (no sensor): a box in the gripper frame, a robot "finger" beside it, a
wall behind. Pass 1's labels are made worse on purpose (object pixels eroded, holes, a planted wrong
patch of wall in one view); pass 2 must give back the true silhouette from the sweep as a whole.
"""

from __future__ import annotations

import re

import cv2
import numpy as np
import pytest
import trimesh

from rslos3d.camera import Camera
from rslos3d.contract import LABEL_OBJECT, LABEL_ROBOT
from rslos3d.object_model import ObjectModel, build_model, carve_model, model_votes, model_voxel_m, pixel_footprint_m
from rslos3d.raycast import cast_mesh, mesh_scene
from rslos3d.relabel import PassView, RelabelConfig, _sigma_at, relabel_frame, sensor_sigma_m
from rslos3d.transforms import inv_T, make_T, rotation_about_axis

CAMERA = Camera(320, 240, np.array([[300.0, 0, 159.5], [0, 300.0, 119.5], [0, 0, 1]]), np.zeros(5), 0.001, "base",
                np.eye(4))
BOX_GRIPPER = make_T(t=np.array([0.0, 0.0, 0.12]))
BOX_EXTENTS_M = (0.06, 0.04, 0.10)
FINGER_GRIPPER = make_T(t=np.array([0.0, 0.035, 0.05]))
FINGER_EXTENTS_M = (0.02, 0.01, 0.06)


def _mesh(extents, T) -> trimesh.Trimesh:
    mesh = trimesh.creation.box(extents=extents)
    mesh.apply_transform(T)
    return mesh


def _render(meshes, T_camera_frame) -> np.ndarray:
    """z-depth (H, W), NaN where nothing is hit, of meshes given in a frame placed at T_camera_frame."""
    mesh = trimesh.util.concatenate(meshes)
    vertices = np.asarray(mesh.vertices, np.float32)
    return cast_mesh(mesh_scene(vertices, np.asarray(mesh.faces)), vertices, inv_T(T_camera_frame), CAMERA).depth_m


def _views(count: int = 10, seed: int = 0):
    """(views, true object masks): the box held in ``count`` poses 0.5 m before the camera, a wall at 0.9 m."""
    rng = np.random.default_rng(seed)
    box, finger = _mesh(BOX_EXTENTS_M, BOX_GRIPPER), _mesh(FINGER_EXTENTS_M, FINGER_GRIPPER)
    wall = _mesh((3.0, 3.0, 0.01), make_T(t=np.array([0.0, 0.0, 0.9])))  # in the camera frame
    views, truths = [], []
    for i in range(count):
        R = rotation_about_axis(np.array([0.0, 1.0, 0.0]), 2 * np.pi * i / count) @ \
            rotation_about_axis(np.array([1.0, 0.0, 0.0]), 0.5 * np.sin(i))
        T_camera_gripper = make_T(R, np.array([0.02 * np.sin(i), 0.01 * np.cos(i), 0.45]))
        object_depth = _render([box], T_camera_gripper)
        robot_depth = _render([finger], T_camera_gripper)
        wall_depth = _render([wall], np.eye(4))
        depth = np.fmin(np.fmin(object_depth, robot_depth), wall_depth).astype(np.float32)
        truth = np.isfinite(object_depth) & ~(robot_depth < object_depth)
        robot = np.isfinite(robot_depth) & ~(object_depth < robot_depth)
        rgb = np.full((*depth.shape, 3), (120, 90, 60), np.uint8)
        rgb[truth] = (200, 40, 40)
        rgb[robot] = (90, 90, 90)
        rgb = np.clip(rgb + rng.normal(0, 4, rgb.shape), 0, 255).astype(np.uint8)
        views.append(PassView(depth, rgb, None, inv_T(T_camera_gripper), CAMERA, robot_depth.astype(np.float32),
                              f"s/{i:06d}"))
        truths.append(truth)
    return views, truths


def _pass1(views, truths, rng, plant_in: int | None = None):
    """Pass-1 labels made worse: a third of the object cut away on a random side, 10 % of the rest lost as
    scattered holes; robot where the finger is; optionally a planted patch of wall labelled object."""
    out = []
    for i, (view, truth) in enumerate(zip(views, truths)):
        labels = np.zeros(truth.shape, np.uint8)
        labels[np.isfinite(view.robot_depth_m) & ~truth] = LABEL_ROBOT
        v, u = np.nonzero(truth)
        angle = rng.uniform(0, 2 * np.pi)
        along = (u - u.mean()) * np.cos(angle) + (v - v.mean()) * np.sin(angle)
        kept = (along < np.quantile(along, 2 / 3)) & (rng.uniform(size=len(u)) > 0.1)
        labels[v[kept], u[kept]] = LABEL_OBJECT
        if i == plant_in:
            labels[10:50, 10:60] = LABEL_OBJECT  # a patch of wall pass 1 took for object
        out.append(PassView(view.depth_m, view.rgb, labels, view.T_gripper_camera, view.camera, view.robot_depth_m,
                            view.key))
    return out


def _iou(a, b) -> float:
    return float((a & b).sum() / max((a | b).sum(), 1))


def test_relabelled_masks_recover_the_true_silhouette_from_degraded_pass1_labels():
    views, truths = _views()
    views = _pass1(views, truths, np.random.default_rng(1))
    config = RelabelConfig()
    model, reason = build_model(views, config, model_voxel_m(pixel_footprint_m(views), config))
    assert model is not None, reason
    model, _ = carve_model(model, (model_votes(model, v, config) for v in views), config)
    before = [_iou(v.labels == LABEL_OBJECT, t) for v, t in zip(views, truths)]
    after = [relabel_frame(model, v, config) for v in views]
    ious = [_iou(r.labels == LABEL_OBJECT, t) for r, t in zip(after, truths)]
    assert np.mean(before) < 0.7
    assert min(ious) > 0.8 and np.mean(ious) > 0.93, ious
    assert all(a > b + 0.15 for a, b in zip(ious, before)), (ious, before)
    for result, view, truth in zip(after, views, truths):
        assert not (result.labels[truth] == LABEL_ROBOT).any()  # no object pixel is called robot
        assert result.depth_agreement > 0.9  # the model lies on the readings
        assert (result.amodal & (result.labels == LABEL_OBJECT)).sum() > 0.85 * result.object_px
        finger = np.isfinite(view.robot_depth_m) & ~truth & (view.depth_m >= view.robot_depth_m - 1e-4)
        assert (result.labels[finger] == LABEL_ROBOT).mean() > 0.9 if finger.any() else True  # the finger is robot


def test_carving_removes_a_planted_wrong_view():
    views, truths = _views()
    views = _pass1(views, truths, np.random.default_rng(2), plant_in=3)
    config = RelabelConfig()
    model, _ = build_model(views, config, model_voxel_m(pixel_footprint_m(views), config))
    carved, stats = carve_model(model, (model_votes(model, v, config) for v in views), config)
    assert stats.triangles_unconfirmed > 0 and stats.views == len(views)

    def patch_triangles(m: ObjectModel) -> int:
        """Triangles near the wall patch (0.9 m deep in view 3): nowhere near the box in the gripper frame."""
        centroids = m.vertices_m[m.triangles].mean(axis=1)
        return int((np.linalg.norm(centroids - BOX_GRIPPER[:3, 3], axis=1) > 0.2).sum())

    assert patch_triangles(model) > 0 and patch_triangles(carved) == 0
    wrong = relabel_frame(carved, views[3], config)
    assert not (wrong.labels[10:50, 10:60] == LABEL_OBJECT).any()
    assert _iou(wrong.labels == LABEL_OBJECT, truths[3]) > 0.9
    uncarved = relabel_frame(model, views[3], config)
    assert (uncarved.labels[10:50, 10:60] == LABEL_OBJECT).sum() > 100  # what carving saved it from


def test_a_frame_pass1_skipped_is_labelled_from_the_model():
    views, truths = _views()
    views = _pass1(views, truths, np.random.default_rng(3))
    skipped = PassView(views[4].depth_m, views[4].rgb, None, views[4].T_gripper_camera, CAMERA, views[4].robot_depth_m,
                       views[4].key)
    views[4] = skipped
    model, _ = build_model(views, RelabelConfig(), model_voxel_m(pixel_footprint_m(views)))
    result = relabel_frame(model, skipped, RelabelConfig())
    assert result.pass1_iou is None and _iou(result.labels == LABEL_OBJECT, truths[4]) > 0.7


def test_too_few_views_give_no_model():
    views, truths = _views(count=2)
    model, reason = build_model(_pass1(views, truths, np.random.default_rng(4)), RelabelConfig())
    assert model is None and "at least 3" in reason


@pytest.mark.parametrize("field, value, expected", [
    ("surface_margin_m", 0.0, "a finite number > 0"), ("carve_min_agreement", 1.5, "a finite number in [0, 1]"),
    ("carve_min_views", 0, "an integer >= 1"), ("carve_pass1_robot", "sometimes", "one of ('always', 'no_meshes', "
                                                                                  "'never')"),
    ("model_source", "everything", "one of ('object', 'foreground')")])
def test_config_refuses_bad_values(field, value, expected):
    with pytest.raises(ValueError, match=re.escape(f"field '{field}': expected {expected}, got {value!r}")):
        RelabelConfig(**{field: value})


def test_carving_in_small_images_pools_evidence_over_pixel_footprints(tmp_path):
    """At 160x120 a pixel's footprint is 4x the 640-px one: carving voxels of a fixed 4 mm ate the coarse model."""
    import json

    from rslos3d.collect import main as collect_main
    from rslos3d.object_model import carve_voxel
    from rslos3d.relabel import RelabelConfig
    from rslos3d.synth.__main__ import main as synth_main

    data = tmp_path / "small"
    assert synth_main(["--out", str(data), "--frames", "8", "--size", "160x120", "--objects", "mug", "banana",
                       "--arm-sweeps", "1", "--background-frames", "1", "--seed", "2"]) == 0
    out = tmp_path / "out"
    assert collect_main([str(data), "--out", str(out), "--arm-mask", "model"]) == 0
    report = json.loads((out / "report.json").read_text())
    carved = {name: entry["carved_triangles"] / max(entry["carved_triangles"] + entry["model_triangles"], 1)
              for name, entry in report["pass2"].items()}
    assert max(carved.values()) < 0.3, carved  # 0.53 of the mug's model with a fixed 4 mm
    assert report["metrics"]["contract"]["object_miou"] > 0.55  # 0.475 with a fixed 4 mm
    with pytest.raises(ValueError, match=r"field 'carve_voxel_footprints': expected a finite number >= 0, got -1$"):
        RelabelConfig(carve_voxel_footprints=-1)
    assert carve_voxel(None, RelabelConfig()).carve_voxel_m == RelabelConfig().carve_voxel_m


def _cylinder_scene(offset_gripper_m=(0.0, 0.0, 0.0)):
    """A 4 cm radius, 10 cm long cylinder 0.8 m before the camera, seen from its side, a wall at 1.5 m: (model in
    the gripper frame, view whose readings are the cylinder moved by ``offset_gripper_m`` and the wall, pass-1
    labels on the moved cylinder, the moved cylinder's true mask)."""
    cylinder = trimesh.creation.cylinder(radius=0.04, height=0.10, sections=64)
    cylinder.apply_transform(make_T(rotation_about_axis(np.array([1.0, 0.0, 0.0]), np.pi / 2)))
    T_camera_gripper = make_T(t=np.array([0.0, 0.0, 0.8]))
    moved = cylinder.copy()
    moved.apply_translation(offset_gripper_m)
    wall = _mesh((4.0, 4.0, 0.01), make_T(t=np.array([0.0, 0.0, 1.5])))
    object_depth = _render([moved], T_camera_gripper)
    depth = np.fmin(object_depth, _render([wall], np.eye(4))).astype(np.float32)
    truth = np.isfinite(object_depth)
    rgb = np.full((*depth.shape, 3), (200, 200, 200), np.uint8)
    rgb[truth] = (200, 40, 40)
    labels = np.where(truth, LABEL_OBJECT, 0).astype(np.uint8)
    model = ObjectModel(np.asarray(cylinder.vertices, np.float32), np.asarray(cylinder.faces, np.uint32), ("s/0",))
    view = PassView(depth, rgb, labels, inv_T(T_camera_gripper), CAMERA, None, "s/000000")
    return model, view, truth


def test_the_outline_of_a_curved_object_is_kept_where_its_surface_recedes():
    """At a cylinder's outline the surface lies 4 cm behind its nearest point: the band's depth test takes the span
    of the model's depths around each pixel, not the nearest one (which put the outline's readings off the object)."""
    model, view, truth = _cylinder_scene()
    result = relabel_frame(model, view, RelabelConfig(pass1_proximity_m=0.0))
    assert _iou(result.labels == LABEL_OBJECT, truth) > 0.97


def test_pass1_object_readings_near_the_model_in_3d_are_kept_where_its_render_misses_them():
    """A view whose readings lie 8 mm off the model (the calibration error between views): its render misses a
    band of the object's pixels, which pass 1 had and which lie within 1.5 cm of the model's surface in 3D."""
    model, view, truth = _cylinder_scene(offset_gripper_m=(0.008, 0.0, 0.0))
    kept = relabel_frame(model, view, RelabelConfig())
    lost = relabel_frame(model, view, RelabelConfig(pass1_proximity_m=0.0, band_px=0, confirm_reach_px=0))
    assert _iou(kept.labels == LABEL_OBJECT, truth) > 0.97
    assert _iou(lost.labels == LABEL_OBJECT, truth) < _iou(kept.labels == LABEL_OBJECT, truth) - 0.03
    # A reading on the wall behind, labelled object by pass 1, lies far from every surface of the model: not kept.
    wall = np.zeros_like(truth)
    wall[5:15, 5:15] = True
    labels = view.labels.copy()
    labels[wall] = LABEL_OBJECT
    planted = relabel_frame(model, PassView(view.depth_m, view.rgb, labels, view.T_gripper_camera, CAMERA, None,
                                            view.key), RelabelConfig())
    assert not (planted.labels[wall] == LABEL_OBJECT).any()


def _gmm(bgr_mean) -> np.ndarray:
    """An OpenCV GrabCut GMM (1, 65) of one component at ``bgr_mean`` (variance 100 per channel)."""
    model = np.zeros(65)
    model[0] = 1.0
    model[5:8] = bgr_mean
    model[20:29] = (np.eye(3) * 100.0).ravel()
    return model[None]


def test_colour_does_not_extend_the_object_over_a_wall_that_looks_like_it_and_reads_nothing():
    """A grey spoon before a white wall the stereo camera reads nothing on: the no-depth extension takes what joins
    the object without a reading and looks like it; where that would add more than half the object, it is refused,
    and a thin part without readings (a 2 px shaft) is still added."""
    from rslos3d.relabel import _extend_without_depth

    depth = np.full((CAMERA.height, CAMERA.width), 1.0, np.float32)
    rgb = np.full((CAMERA.height, CAMERA.width, 3), (30, 30, 30), np.uint8)
    obj = np.zeros(depth.shape, bool)
    obj[100:140, 100:140] = True
    rgb[obj] = (40, 40, 200)  # RGB of a red object
    shaft = np.zeros_like(obj)
    shaft[119:121, 140:170] = True  # its thin handle: no reading, its colour
    depth[shaft], rgb[shaft] = np.nan, (40, 40, 200)
    view = PassView(depth, rgb, None, np.eye(4), CAMERA, None, "s/0")
    colours = (_gmm((200, 40, 40)), _gmm((30, 30, 30)))  # object, background (BGR)
    grown = _extend_without_depth(obj, view, np.zeros_like(obj), colours, RelabelConfig())
    assert grown[shaft].all() and (grown & ~obj & ~shaft).sum() == 0
    wall = np.zeros_like(obj)
    wall[60:200, 140:220] = True  # a wall the object's colour, read nothing on, beside it
    depth[wall], rgb[wall] = np.nan, (40, 40, 200)
    view = PassView(depth, rgb, None, np.eye(4), CAMERA, None, "s/0")
    assert np.array_equal(_extend_without_depth(obj, view, np.zeros_like(obj), colours, RelabelConfig()), obj)
    flooded = _extend_without_depth(obj, view, np.zeros_like(obj), colours, RelabelConfig(no_depth_max_share=100.0))
    assert flooded.sum() > 2 * obj.sum()


def test_a_shadow_the_other_views_see_through_is_not_object_and_a_shaft_none_reads_is():
    """Beside the held box one view reads nothing on a patch of wall the box's colour (a structured-light shadow):
    colour alone adds it. The sweep's other views read the wall through where it would be, at every depth of the
    box's span: it is not added, but for its pixels whose ray passes within the carving's margin of the box. A 3 mm
    shaft on the box that no view reads depth on (and that shows the box's colour) is kept: at its own depth no view
    sees through it."""
    import cv2

    from rslos3d.object_model import FreeSpace
    from rslos3d.relabel import _extend_without_depth

    shaft_mesh = _mesh((0.06, 0.003, 0.003), make_T(t=np.array([0.06, 0.0, 0.12])))
    views, truths = _views(10)
    unread = []
    for i, view in enumerate(views):
        shaft_depth = _render([shaft_mesh], inv_T(view.T_gripper_camera))
        shaft = np.isfinite(shaft_depth) & ~(view.depth_m < shaft_depth)
        depth, rgb = view.depth_m.copy(), view.rgb.copy()
        depth[shaft], rgb[shaft] = np.nan, (200, 40, 40)
        views[i] = PassView(depth, rgb, None, view.T_gripper_camera, CAMERA, view.robot_depth_m, view.key)
        unread.append(shaft)
    view, box = views[0], truths[0]
    rows, cols = np.nonzero(box)
    shadow = np.zeros_like(box)
    shadow[rows.min():rows.min() + 20, cols.min() - 12:cols.min()] = True  # left of the box, touching it
    shadow &= ~box & ~unread[0] & ~np.isfinite(view.robot_depth_m)
    depth, rgb = view.depth_m.copy(), view.rgb.copy()
    depth[shadow], rgb[shadow] = np.nan, (200, 40, 40)
    view = PassView(depth, rgb, None, view.T_gripper_camera, CAMERA, view.robot_depth_m, view.key)
    views[0] = view
    assert shadow.sum() > 100 and unread[0].sum() > 30 and shadow.sum() + unread[0].sum() < 0.5 * box.sum()
    colours = (_gmm((40, 40, 200)), _gmm((60, 90, 120)))  # the box's and the wall's colour, BGR
    robot_here = np.isfinite(view.robot_depth_m)
    config = RelabelConfig()
    by_colour = _extend_without_depth(box, view, robot_here, colours, config)
    assert by_colour[shadow].all() and by_colour[unread[0]].all()
    free_space = FreeSpace.of(views, config.free_space_views, len(views))
    object_depths = _render([_mesh(BOX_EXTENTS_M, BOX_GRIPPER)], inv_T(view.T_gripper_camera))[box]
    span_m = (float(object_depths.min()), float(object_depths.max()))
    checked = _extend_without_depth(box, view, robot_here, colours, config, free_space, span_m)
    # Within free_margin_m (2 cm) of the box's surface nothing is carved (sensor noise): the shadow's pixels whose ray
    # passes that close to the box stay ambiguous; 2 cm is 13 px at 0.45 m, the box's side faces recede.
    far_out = shadow & (cv2.distanceTransform((~box).astype(np.uint8), cv2.DIST_L2, 5) > 6)
    assert far_out.sum() > 50 and not checked[far_out].any()
    assert checked[shadow].mean() < 0.6
    assert checked[unread[0]].mean() > 0.9  # a few edge pixels of the 2 px shaft may fall between the tried depths


def _thin_bar_before_a_plate(bar_gap_m: float, bar_width_m: float = 0.008):
    """(model, view, bar mask): a thin bar (the object, 8 mm wide: a fork's handle) held ``bar_gap_m`` in front of a
    robot plate (the flange) 1.2 m from the camera, a wall behind; the bar's colour close to the plate's, so colour
    cannot tell them; readings with 2 mm noise; pass 1 labelled the bar robot (the plate's render covers it)."""
    rng = np.random.default_rng(5)
    T_camera_gripper = make_T(t=np.array([0.0, 0.0, 1.2]))
    plate_z = 0.02
    bar = _mesh((bar_width_m, 0.16, 0.008), make_T(t=np.array([0.0, 0.0, plate_z - bar_gap_m - 0.004])))
    plate = _mesh((0.12, 0.2, 0.02), make_T(t=np.array([0.0, 0.0, plate_z + 0.01])))
    wall = _mesh((3.0, 3.0, 0.01), make_T(t=np.array([0.0, 0.0, 2.5])))
    bar_depth, plate_depth = _render([bar], T_camera_gripper), _render([plate], T_camera_gripper)
    depth = np.fmin(np.fmin(bar_depth, plate_depth), _render([wall], np.eye(4))).astype(np.float32)
    depth = (depth + rng.normal(0, 0.002, depth.shape)).astype(np.float32)
    truth = np.isfinite(bar_depth)
    rgb = np.full((*depth.shape, 3), (150, 140, 120), np.uint8)
    rgb[np.isfinite(plate_depth)] = (95, 95, 100)
    rgb[truth] = (90, 92, 98)
    labels = np.where(np.isfinite(plate_depth) | truth, LABEL_ROBOT, 0).astype(np.uint8)
    view = PassView(depth, rgb, labels, inv_T(T_camera_gripper), CAMERA, plate_depth.astype(np.float32), "s/000000")
    model = ObjectModel(np.asarray(bar.vertices, np.float32), np.asarray(bar.faces, np.uint32), ("s/000000",))
    return model, view, truth


def test_a_thin_object_in_front_of_the_hand_is_object_not_robot():
    zorder = RelabelConfig(zorder_sigmas=2.5)
    model, view, bar = _thin_bar_before_a_plate(0.02)
    result = relabel_frame(model, view, zorder)
    assert (result.labels[bar] == LABEL_OBJECT).mean() > 0.9
    assert (result.labels[np.isfinite(view.robot_depth_m) & ~bar] == LABEL_ROBOT).mean() > 0.95
    # Without readings on it (a dark handle the stereo camera cannot match), the model in front of the hand decides
    # inside its outline band; the band itself, without readings, could be a stereo shadow beside the model.
    model, view, bar = _thin_bar_before_a_plate(0.02, 0.04)
    dark = PassView(np.where(bar, np.nan, view.depth_m).astype(np.float32), view.rgb, view.labels,
                    view.T_gripper_camera, CAMERA, view.robot_depth_m, view.key)
    labels = relabel_frame(model, dark, zorder).labels
    interior = cv2.erode(bar.astype(np.uint8), np.ones((9, 9), np.uint8)).astype(bool)
    assert (labels[interior] == LABEL_OBJECT).all()


def test_the_sensor_noise_is_measured_on_the_robot_and_grows_with_depth_squared():
    _, view, bar = _thin_bar_before_a_plate(0.02)
    sigma_m, at_m = sensor_sigma_m(view.depth_m, view.robot_depth_m, RelabelConfig())
    assert sigma_m == pytest.approx(0.002, rel=0.15) and at_m == pytest.approx(1.22, abs=0.01)  # 2 mm drawn at 1.22 m
    assert _sigma_at((sigma_m, at_m), np.array([2 * at_m]))[0] == pytest.approx(4 * sigma_m)
    assert sensor_sigma_m(view.depth_m, np.where(bar, view.robot_depth_m, np.nan), RelabelConfig()) is None  # too few


def test_a_frame_where_the_model_is_out_of_view_is_labelled_without_an_object():
    model, view, bar = _thin_bar_before_a_plate(0.02)
    behind = PassView(view.depth_m, view.rgb, np.zeros_like(view.labels), make_T(t=np.array([0.0, 0.0, 5.0])),
                      CAMERA, view.robot_depth_m, view.key)  # the gripper (and the model) behind the camera
    result = relabel_frame(model, behind, RelabelConfig(zorder_sigmas=2.5))
    assert result.object_px == 0 and not (result.labels == LABEL_OBJECT).any()


def test_views_travel_to_workers_whole_and_smaller():
    """A view pickled for pass 2's workers (and pass 1's frame handed back) comes back equal, its mostly empty
    full-frame arrays (robot render, held regions, scene change) sent as their boxes."""
    import pickle

    from rslos3d.pass2 import Pass1Frame
    from rslos3d.static_scene import SceneChange

    H, W = CAMERA.height, CAMERA.width
    rng = np.random.default_rng(0)
    robot = np.full((H, W), np.nan, np.float32)
    robot[40:120, 60:160] = rng.random((80, 100))
    held = np.zeros((H, W), bool)
    held[60:140, 100:180] = rng.random((80, 80)) > 0.3
    change = SceneChange(held & (rng.random((H, W)) > 0.5), held.copy(), 3)
    view = PassView(rng.random((H, W)).astype(np.float32), rng.integers(0, 255, (H, W, 3), np.uint8),
                    rng.integers(0, 3, (H, W)).astype(np.uint8), np.eye(4), CAMERA, robot, "sweep/000", held, 1.5,
                    change, np.zeros((H, W), bool))
    data = pickle.dumps(view, protocol=pickle.HIGHEST_PROTOCOL)
    back = pickle.loads(data)
    for name in ("depth_m", "rgb", "labels", "robot_depth_m", "held_region", "reach"):
        a, b = getattr(view, name), getattr(back, name)
        assert a.dtype == b.dtype and np.array_equal(a, b, equal_nan=True), name
    assert np.array_equal(back.change.changed, change.changed) and np.array_equal(back.change.known, change.known)
    assert (back.key, back.halo_px, back.change.robot_margin_px) == ("sweep/000", 1.5, 3)
    whole = H * W * (4 + 3 + 1 + 4 + 1 + 1 + 2)  # every array at full size
    assert len(data) < 0.7 * whole
    frame = Pass1Frame(view.rgb, view.depth_m, view.labels, (40, 120, 60, 160), robot[40:120, 60:160], held, change)
    again = pickle.loads(pickle.dumps(frame, protocol=pickle.HIGHEST_PROTOCOL))
    assert np.array_equal(again.reach, held) and np.array_equal(again.change.changed, change.changed)
    assert again.robot_box == frame.robot_box and np.array_equal(again.robot_depth_box_m, frame.robot_depth_box_m)
