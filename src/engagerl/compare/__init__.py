"""The kernel agents and the deep baselines side by side (docs/baselines.md).

* :mod:`engagerl.compare.tune`: the fair tuning, the same random-search budget for every kernel
  agent with the project's sweep engine, giving the ``tuned`` preset (``engagerl tune``);
* :mod:`engagerl.compare.run`: every agent on every protocol, the interquartile mean with its
  stratified-bootstrap interval, P(meta beats X), the Table I-IV metrics, ``compare.md``,
  ``compare.csv`` and figures (``engagerl compare``).
"""
