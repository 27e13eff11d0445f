"""Head pose to engagement, for a robot: the estimator for real yaw samples
(:mod:`~engagerl.headpose.estimator`), the tracker files it reads
(:mod:`~engagerl.headpose.trackers`: OpenFace, yaw CSV and JSON lines, cube scenes) and the
``engagerl estimate`` subcommand (:mod:`~engagerl.headpose.cli`).

The simulated person's trial, which the kernels run, is :mod:`engagerl.kernels.headpose`.
"""
