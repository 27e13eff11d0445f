"""The interaction scene in 3D (extra ``scene``: MuJoCo): a robot points at one of six cubes and a
person's head turns. See docs/scene.md.

* :mod:`engagerl.scene.sim`: the MuJoCo model (``model.xml``), one trial of gesture, head and
  sensors (:class:`~engagerl.scene.sim.ScenePhysics`), the person and the tracker
  (:class:`~engagerl.scene.sim.Interaction`);
* :mod:`engagerl.scene.session`: the online agent in the scene, the reproduction's protocols,
  Tables I-IV in the scene;
* :mod:`engagerl.scene.env`: the Gymnasium environment ``engagerl/Scene-v0``;
* :mod:`engagerl.scene.video`: ``scene.mp4`` and ``summary.png``;
* :mod:`engagerl.scene.cli`: ``engagerl scene``.

Importing this package needs nothing beyond the core; its modules import MuJoCo when used.
Without a display (no ``DISPLAY``) and no ``MUJOCO_GL`` chosen, rendering defaults to
``MUJOCO_GL=egl`` (headless, Mesa or a GPU driver); ``MUJOCO_GL=osmesa`` is the fallback.
"""

import os as _os

if "MUJOCO_GL" not in _os.environ and not _os.environ.get("DISPLAY"):
    _os.environ["MUJOCO_GL"] = "egl"  # read by mujoco when it is first imported
