"""EngageRL: hybrid reinforcement learning with meta-learned exploration for social robots.

Reproduces Khamassi et al. (IEEE TCDS 2018) and its follow-up on head-pose engagement
estimation. Main entry points: :func:`engagerl.engine.simulate` (batched runs),
:class:`engagerl.agent.OnlineAgent` (one robot, step by step), the Gymnasium environment
``engagerl/TCDS-v0`` and the ``engagerl`` command line.
"""

from engagerl.errors import UsageError
from engagerl.models import MODELS, get_model, preset_params
from engagerl.task import TaskConfig

__version__ = "0.1.0"

__all__ = ["MODELS", "TaskConfig", "UsageError", "__version__", "get_model", "preset_params"]


def _register_envs() -> None:
    """Register the Gymnasium environments when Gymnasium is already loaded (importing it
    here would slow every ``engagerl`` command); ``import engagerl.envs`` always registers."""
    import sys

    if "gymnasium" in sys.modules:
        from engagerl.envs import register

        register()


_register_envs()
