"""rslos3d: a robot labels the objects it holds, from depth, its URDF and joint readings.

Architecture (one module per topic, one stage per module):

- ``contract``   the data contract's constants: label values, the 640 px reference width
- ``errors``     the exception types for bad input (file or config, field, expectation); config field checks
- ``transforms`` SE(3) helpers: 4x4 transforms ``T_to_from`` (compose, invert, validate), twists, quaternions
- ``camera``     ``Camera`` (intrinsics, distortion, mount) and ``rslos3d.camera/1`` I/O
- ``geometry``   back-projection of depth and projection of points, Open3D helpers
- ``imageio``    validated PNG reading and atomic writing
- ``sweep``      ``Sweep`` / ``FrameRecord`` and ``rslos3d.sweep/1`` and dataset I/O
- ``urdf``       URDF text clean-up, visual/material parsing, mesh path resolution
- ``robot``      ``RobotModel``: pytorch-kinematics FK, camera pose, posed visual meshes
- ``foreground``, ``refine``, ``objectmask``, ``robot_render``, ``fusion``, ``coco``, ``calibration``:
  the stages (pure functions over arrays); ``srn/`` the self-recognition network; ``bag/`` the bag import
- ``engines``    where per-frame work runs (this process, local workers, Ray actors); lost workers replaced
- ``lock``, ``exits``  one run per output folder (a lease in OUT); the exit codes, SIGTERM as Ctrl-C
- ``pipeline/``  ``collect``: config, one frame, journal, workers, the hand, calibration / time offset, the run;
  ``pipeline.report_markdown`` its reports; ``clouds`` its fusion step; ``pass2``, ``relabel``, ``object_model`` pass 2
- ``collect``, ``train_srn``, ``evaluate``, ``export_coco``, ``export_bop``, ``view``, ``calib``, ``import_bag``,
  ``synth``, ``plan``: the CLIs (docs/cli/); ``planning/`` the sweep planner (IK, collisions, views, next best views)
- ``synth/``     the synthetic RGB-D sweep renderer (the embedded demo)

docs/architecture.md lists every module.
"""

import time as _time

__version__ = "0.1.0"
IMPORTED_AT = _time.perf_counter()
"""``time.perf_counter()`` when the package was first imported: where a run's start-up is counted from
(``report.json``'s ``wall_s``)."""
