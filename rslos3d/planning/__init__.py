"""Sweeps planned for the robot: which joint configurations to record so the held object labels well.

- ``config``     ``PlanConfig``: every threshold with its unit and source
- ``kinematics`` ``PlanRobot``: the robot, its camera and gripper for planning; joint sampling, batched view
  geometry from FK, and the view IK (object position in the camera + viewing direction in the gripper)
- ``collision``  self-collision of the posed link meshes (adjacent and always-touching pairs left out), the held
  object and the known scene (boxes)
- ``views``      a view's geometric quality: the object's size in px, its distance, links hiding it or behind it
- ``planner``    ``plan_sweep`` (N views spread over the reachable viewing directions, IK-refined, ordered for a
  short collision-checked path) and ``next_best_views`` (the views that see most of an output's unobserved surface)
- ``plan_file``  PLAN.json (``rslos3d.plan/1``) and its CSV for robot controllers

The CLI: ``python -m rslos3d.plan`` (docs/cli/plan.md).
"""
