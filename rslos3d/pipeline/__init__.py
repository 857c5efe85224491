"""The labelling pipeline over sweeps (``collect``): per frame FK, 3D foreground, refinement, labels; journal, report.

``collect`` writes the contract's output folder::

    OUT/labels/<sweep>/<id>.png   0 background, 1 robot, 2 object (object sweeps: pass 2's)
    OUT/pass1/<sweep>/<id>.png    pass 1's labels of the object sweeps pass 2 relabelled
    OUT/amodal/<sweep>/<id>.png   the object model's whole silhouette (2) in each frame (pass 2)
    OUT/overlays/<sweep>/<id>.png labels over RGB for a sample of frames
    OUT/srn/srn.pt                the SRN trained on the arm sweeps (and srn.pt.resume, its training state)
    OUT/hand/<urdf>__<link>.ply   each robot's unmodelled hand learned from its arm sweeps (gripper frame)
    OUT/calib/                    cameras corrected by --calibrate auto (<camera>.corrected.json)
    OUT/journal/<sweep>.jsonl     one line per finished frame (what makes a rerun resume)
    OUT/clouds/<object>.ply       each object fused over its sweep in the gripper frame (+ _mesh.ply, fusion.json)
    OUT/coco/                     COCO instances of the object labels (train/val.json, images/, export.json)
    OUT/view.html                 the clouds and one frame in 3D (Meshcat, a self-contained page)
    OUT/report.json, report.md    per-frame status and reasons, per-stage timings

Order of work: arm and background sweeps are labelled first (the kinematic foreground Mfg is
the arm label); the SRN is trained on them (or given with ``srn_checkpoint``); then each object
sweep frame gets Mobject = open(Mfg AND NOT Msrn, J3) (pass 1, into ``OUT/pass1/``), and with
``passes=2`` (the default) the whole sweep is labelled again from its fused, carved object model
(``relabel``, ``pass2``: ``OUT/labels/``, ``OUT/amodal/``), which also fuses its cloud.
``method='browatzki'`` labels object sweeps with the pixel-model baseline instead;
``arm_mask='model'`` subtracts the arm rendered from the URDF's meshes instead of the SRN's.

A frame that cannot be labelled (no valid depth, joints outside limits or NaN, robot out of
view, nothing seeded, empty foreground, an unreadable image) is skipped with its reason; the
run goes on. Errors that would hit every frame (unknown joint names, a camera whose size
disagrees with the images, a mount link the URDF lacks) stop the run before any work.

One concern per module: ``config`` (CollectConfig), ``frame`` (one frame labelled), ``journal`` (resume),
``workers`` (what a worker runs and caches), ``hands`` (the learned hand), ``prepare`` (calibration, time offset),
``run`` (``collect`` itself); ``report_markdown`` writes the reports and ``summary`` holds what they are made from.
"""

from .config import ARM_MASKS, CALIBRATE, METHODS, OUTPUT_ONLY_FIELDS, PASSES, CollectConfig
from .run import CollectSummary, collect

__all__ = ["ARM_MASKS", "CALIBRATE", "METHODS", "OUTPUT_ONLY_FIELDS", "PASSES", "CollectConfig", "CollectSummary",
           "collect"]
