"""What a robot with the core install alone (`pip install engagerl`) runs: no SciPy, no extras.

CI runs this in a virtual environment holding only the core's dependencies; it fails if any
of these paths imports an optional package.
"""

from __future__ import annotations

import importlib.util
import subprocess
import sys

for extra in ("scipy", "gymnasium", "pandas", "matplotlib", "tqdm"):
    assert importlib.util.find_spec(extra) is None, f"{extra} is installed: not a core-only env"

from engagerl.agent import OnlineAgent  # noqa: E402
from engagerl.headpose.estimator import EngagementEstimator  # noqa: E402

est = EngagementEstimator()
e_hat = est.update([1.0, -2.0, 0.5, 3.0, -1.0], 0.0)
lo, hi = est.spread_interval(4.0, 5)
assert 0.0 <= lo < hi, (lo, hi)
agent = OnlineAgent("meta", preset="tcds-best", seed=1)
d = agent.act()
for _ in range(100):
    d = agent.learn(e_hat / 10.0)
assert 1 <= d.action <= 6
r = subprocess.run([sys.executable, "-m", "engagerl.cli", "run", "--model", "meta",
                    "--runs", "3", "--task", "blocks=1,block_length=50"],
                   capture_output=True, text=True)
assert r.returncode == 0, r.stderr
print(f"core-only install: estimator, online agent and `engagerl run` work (e_hat {e_hat:.3f})")
