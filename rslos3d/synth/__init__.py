"""Synthetic RGB-D sweeps with exact ground truth, rendered on the CPU with Open3D's ``RaycastingScene``.

Modules, in the order a frame is made:

- ``textures``  procedural texture atlas (wood, paint, fabric, stripes...) for triplanar mapping
- ``surfaces``  ``Surface``: a triangle mesh with per-face colour/texture and a label; from trimesh or a URDF
- ``objects``   procedural YCB-like objects and mesh files (YCB OBJ with texture) as surfaces
- ``room``      a textured room: floor, walls, door, table, shelf and clutter
- ``profile``   ``SynthProfile``: which joints a sweep moves, the grasp, the camera placement
- ``poses``     sweep joint poses: joint grid, head aim at the gripper, grasp, background views
- ``render``    ray casting, Lambertian shading with two lights and shadows, labels from geometry ids
- ``noise``     structured-light depth noise (Nguyen et al. 2012), shadows, dropouts, quantisation
- ``dataset``   writes a dataset folder in the ``rslos3d.sweep/1`` layout, plus a contact sheet
"""
