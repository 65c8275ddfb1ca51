"""Writers of data-set layouts from the synthetic scenes, for tests and demonstrations: the evaluation layouts,
BlendedMVS, COLMAP models and the DTU point-cloud ground truth."""
