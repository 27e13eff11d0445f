"""Head pose to engagement, for a robot: the estimator for real yaw samples
(:mod:`~engagerl.headpose.estimator`), the tracker files it reads
(:mod:`~engagerl.headpose.trackers`: OpenFace, yaw CSV and JSON lines, cube scenes) and the
``engagerl estimate`` subcommand (:mod:`~engagerl.headpose.cli`).

The simulated person's trial, which the kernels run, is :mod:`engagerl.kernels.headpose`.
"""

TASK_SETTINGS: dict[str, str] = {
    "sigma_n": "sigma_n", "k": "hp_k", "width": "hp_width",
    "noise_correction": "hp_noise_correction", "msd_reference": "hp_msd_reference",
    "mapping": "hp_map", "eta1": "eta1", "eta2": "eta2", "e0": "e0", "e_min": "e_min",
    "e_max": "e_max", "lam": "lam"}
"""Each field of :class:`~engagerl.headpose.estimator.HeadposeConfig` by its name as a task
setting (``--task hp_k=2``: a field of :class:`~engagerl.task.TaskConfig`), the user-facing
spellings kept as aliases; ``confidence`` has none (the simulated task has no interval). Here,
with no import, so that ``engagerl estimate --help`` lists them without loading the kernels."""
