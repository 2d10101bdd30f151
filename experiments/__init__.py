"""Everything that runs policies in environments and measures them.

- :mod:`experiments.rollout`: build the environment stack a policy needs, run an episode, record it.
- :mod:`experiments.metrics`: the one definition of each episode metric and each summary.
- :mod:`experiments.evaluation`: named agents, evaluation jobs, the comparison table.
- :mod:`experiments.training`: PPO training stacks, the evaluation callback, model export.
- :mod:`experiments.studies`: the paper's two simulation studies.
- :mod:`experiments.figures`: the study figures, the evaluation plots and the maps' figures.
- :mod:`experiments.maps`: the shield's feasibility map and the time-to-dock map over the start space.
- :mod:`experiments.animation`: an episode as a GIF (frames from an ``Episode``'s arrays, any port pose).

This package sits above :mod:`slider_gym` (the model and the environment) and above
:mod:`shields` and :mod:`agents` (side by side); the scripts ``train.py``,
``evaluate.py`` and ``benchmarks/`` sit on top of it.
"""
