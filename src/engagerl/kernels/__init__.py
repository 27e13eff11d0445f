"""The hot path: every Numba kernel of the project, and nothing above them.

The kernels import only :mod:`engagerl.models`, :mod:`engagerl.task`, :mod:`engagerl.errors`
and each other:

* :mod:`~engagerl.kernels.layout` -- the flat arrays' index blocks;
* :mod:`~engagerl.kernels.rules` -- the agent's rules, one small function per equation;
* :mod:`~engagerl.kernels.grid` -- the parameter's draw on the grid;
* :mod:`~engagerl.kernels.ktd` -- KTD-Q's update;
* :mod:`~engagerl.kernels.select` -- the bandit baselines' selection;
* :mod:`~engagerl.kernels.headpose` -- the head-pose channel's jitted trial;
* :mod:`~engagerl.kernels.vmath` -- the exponential every path shares;
* :mod:`~engagerl.kernels.rng` -- the counter-based random streams;
* :mod:`~engagerl.kernels.scalar` -- the step loop, one run at a time;
* :mod:`~engagerl.kernels.lockstep` -- blocks of runs vectorised across runs.

Which path runs a call is decided in :mod:`engagerl.engine` (``backend="auto"``).
"""
