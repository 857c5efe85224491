"""The self-recognition network (SRN): the robot learns its own arm from arm sweeps labelled by ``collect``.

    model.py     the compact FCN (default) and torchvision Mask R-CNN, one checkpoint format, ``ArmSegmenter``
    augment.py   background substitution, foreground-object superposition, photometric and flip augmentation
    data.py      the training set from collect's arm labels (never gt/), background pool, split by frame
    train.py     the training loop: per-epoch validation IoU, best checkpoint, resume, deterministic by seed
"""
