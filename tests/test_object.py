"""Object labels: Mobject = open(Mfg AND NOT Marm, J3), the Browatzki baseline, the arm rendered from the URDF."""

from __future__ import annotations

import numpy as np

from rslos3d.browatzki import BrowatzkiConfig, browatzki_mask
from rslos3d.contract import LABEL_BACKGROUND, LABEL_OBJECT, LABEL_ROBOT
from rslos3d.objectmask import compose_labels, object_mask
from rslos3d.robot import RobotModel
from rslos3d.robot_render import render_robot, robot_mesh, visible_robot_mask


def test_object_mask_subtracts_the_arm_and_opens_away_slivers():
    foreground = np.zeros((480, 640), bool)  # J3 is 3 px at 640 wide
    foreground[10:40, 10:50] = True
    arm = np.zeros_like(foreground)
    arm[10:40, 10:30] = True
    arm[10:40, 32:50] = True  # leaves a 2 px sliver at columns 30-31
    arm[20:30, 40:50] = False  # and a 10x10 object
    obj = object_mask(foreground, arm)
    assert obj[21:29, 41:49].all()
    assert not obj[:, 30:32].any()
    labels = compose_labels(foreground, obj)
    assert labels[25, 45] == LABEL_OBJECT and labels[15, 15] == LABEL_ROBOT and labels[0, 0] == LABEL_BACKGROUND


def test_object_pixels_stay_in_the_held_region():
    foreground = np.zeros((480, 640), bool)
    foreground[100:200, 100:400] = True
    arm = np.zeros_like(foreground)
    held = np.zeros_like(foreground)
    held[:, 250:] = True  # the arm the SRN missed at columns 100-250 lies outside the hand's reach
    obj = object_mask(foreground, arm, held_region=held)
    assert obj[110:190, 260:390].all() and not obj[:, :250].any()
    from rslos3d.objectmask import ObjectConfig

    assert object_mask(foreground, arm, ObjectConfig(held_region_only=False), held)[150, 150]


def test_held_region_widens_the_grabcut_band_only_there():
    from rslos3d.foreground import held_object_region
    from rslos3d.refine import RefineConfig, refine

    rng = np.random.default_rng(0)
    rgb = np.clip(rng.normal(60, 8, (480, 640, 3)), 0, 255).astype(np.uint8)
    rgb[200:280, 200:300] = (230, 40, 40)  # a red part with a reading
    rgb[200:280, 300:330] = (230, 40, 40)  # and its continuation without one, 30 px wide (20 within the band)
    rgb[200:280, 330:345] = (230, 40, 40)  # and 15 px more, beyond the 9 px band
    depth = np.full((480, 640), 2.0, np.float32)
    depth[200:280, 200:300] = 1.0
    depth[190:290, 300:345] = np.nan
    m0 = np.isfinite(depth) & (depth < 1.5)
    narrow = refine(m0, rgb, depth, RefineConfig())
    held = np.zeros_like(m0)
    held[:, 250:] = True
    wide = refine(m0, rgb, depth, RefineConfig(), held)
    assert not narrow[240, 310] and wide[240, 300:318].all() and not wide[240, 330]  # J41: 20 px either side
    # held_object_region: points inside the sphere, and missing readings whose ray passes through it
    from rslos3d.camera import Camera

    camera = Camera(640, 480, np.array([[525.0, 0, 319.5], [0, 525.0, 239.5], [0, 0, 1]]), np.zeros(5), 0.001, "base",
                    np.eye(4))
    depth = np.full((480, 640), 3.0, np.float32)
    depth[240, 320] = 1.0
    depth[0, 0] = np.nan
    depth[240, 330] = np.nan
    region = held_object_region(depth, camera, np.array([0.0, 0.0, 1.0]), 0.1)
    assert region[240, 320] and not region[240, 100] and region[240, 330] and not region[0, 0]


def test_browatzki_finds_an_unlikely_patch_inside_the_inner_box():
    rng = np.random.default_rng(0)
    rgb = np.clip(rng.normal(120, 5, (480, 640, 3)), 0, 255).astype(np.uint8)
    rgb[200:260, 300:360] = (250, 20, 20)  # the object: far from the ring's colours
    rgb[0:50, 0:50] = (250, 20, 20)  # the same colour outside the inner box: not object
    mask = browatzki_mask(rgb, (330, 230))
    assert mask[200:260, 300:360].all()
    assert not mask[0:50, 0:50].any()
    assert mask.sum() < 60 * 60 * 1.05  # ring-like noise stays above 1e-15
    # The boxes scale with the image: at half size the same scene gives the same mask, halved.
    small = browatzki_mask(rgb[::2, ::2], (165, 115))
    assert small[100:130, 150:180].all() and small.sum() < 30 * 30 * 1.1


def test_browatzki_off_image_gives_an_empty_mask():
    rgb = np.zeros((48, 64, 3), np.uint8)
    assert not browatzki_mask(rgb, (-500, -500), BrowatzkiConfig()).any()


def test_rendered_arm_has_the_known_depth_and_yields_to_occluders(two_link_urdf, small_camera):
    robot = RobotModel(two_link_urdf)
    mesh = robot_mesh(robot)
    assert mesh is not None and set(mesh.links) == {"upper", "lower"}
    # Camera at the base origin looking along +x: the upper-arm box (x 0..0.4 at z 0.5) is above the view;
    # put the camera 1 m back at the arm's height instead, looking along +x at the straight arm.
    T_base_link = robot.forward_kinematics(np.zeros(len(robot.joint_names)))
    T_base_camera = np.array([[0, 0, 1, -1.0], [-1, 0, 0, 0], [0, -1, 0, 0.5], [0, 0, 0, 1]], float)
    render = render_robot(mesh, T_base_link, T_base_camera, small_camera)
    v, u = 23, 31  # the image centre looks down the arm's axis: the box's near face at x = 0 is 1 m away
    assert render.mask[v, u]
    assert abs(render.depth_m[v, u] - 1.0) < 1e-4
    assert mesh.links[render.link[v, u]] == "upper"
    depth = np.full(render.depth_m.shape, np.nan, np.float32)
    assert visible_robot_mask(render, depth, 0.02)[v, u]  # no reading: the model stands
    depth[v, u] = 0.7  # something 0.3 m in front of the arm
    assert not visible_robot_mask(render, depth, 0.02)[v, u]
    depth[v, u] = 1.01
    assert visible_robot_mask(render, depth, 0.02)[v, u]


def test_the_halo_ring_of_an_object_is_decided_by_its_colour():
    from rslos3d.objectmask import trim_halo

    rgb = np.zeros((80, 80, 3), np.uint8)
    rgb[...] = (90, 110, 130)  # a grey-blue wall
    yy, xx = np.mgrid[:80, :80]
    disc = (yy - 40) ** 2 + (xx - 40) ** 2 <= 15 ** 2
    rgb[disc] = (200, 40, 30)  # a red ball
    rng = np.random.default_rng(0)
    rgb = np.clip(rgb + rng.normal(0, 6, rgb.shape), 0, 255).astype(np.uint8)
    fattened = (yy - 40) ** 2 + (xx - 40) ** 2 <= 19 ** 2  # its depth spread 4 px onto the wall
    trimmed = trim_halo(fattened, rgb, 4.0, np.zeros_like(disc))
    assert (trimmed & disc).sum() / (trimmed | disc).sum() > 0.97
    thin = np.zeros_like(disc)
    thin[38:43, 10:70] = True  # thinner than twice the halo: no core to learn its colour from
    assert np.array_equal(trim_halo(thin, rgb, 4.0, np.zeros_like(disc)), thin)
