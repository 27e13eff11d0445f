"""Parameter sweeps: a sweep file -> settings -> chunks -> executor -> Parquet.

A sweep is data (:class:`~engagerl.sweep.spec.SweepSpec`, read from a TOML file), expanded
into numbered settings by :class:`~engagerl.sweep.plan.Plan`, run chunk by chunk by an
executor (:mod:`engagerl.sweep.executors`) through the batched engine, and stored one
Parquet file per finished chunk (:mod:`engagerl.sweep.store`). :mod:`engagerl.sweep.analyze`
turns a results directory into a best-settings table and a plot.

Determinism: setting ``i`` of a sweep runs with ``seed = sweep seed`` and
``run_ids = i * runs + r`` (r = 0..runs-1), and its random parameter values come from a
stream keyed by the sweep seed and ``i`` alone, so results never depend on the chunk size,
the number of workers or the executor.
"""

from engagerl.sweep.plan import Plan, WorkUnit
from engagerl.sweep.runner import SweepReport, run_sweep
from engagerl.sweep.spec import SweepSpec, load_spec, parse_spec, shipped_sweeps
from engagerl.sweep.store import SweepStore, load_results

__all__ = [
    "Plan",
    "SweepReport",
    "SweepSpec",
    "SweepStore",
    "WorkUnit",
    "load_results",
    "load_spec",
    "parse_spec",
    "run_sweep",
    "shipped_sweeps",
]
