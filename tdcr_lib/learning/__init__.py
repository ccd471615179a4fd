"""The learned shape models and their training.

- :mod:`.shape_node`, :mod:`._node_kernel`: the Shape-NODE, paper eqs. (4)-(9): an augmented
  neural ODE in arc length, ``T' = T [xi_prior(q) + delta_xi_theta]``, integrated segment by
  segment (eq. 9's ``ODESolver``; the ``lie_euler`` step keeps the frames in SO(3)), and its
  compiled inference engine.
- :mod:`.odesolve`: the fixed-grid solvers and dopri5 (torchdiffeq) behind ``ODESolver``.
- :mod:`.shape_baselines`: the comparison's end-to-end MLP and arc-length GRU shape models.
- :mod:`.data`: shape datasets from the truth robot, with checked save and load.
- :mod:`.shape_training`: ``train_shape_node`` and its loss (the paper's ``Loss_1``, the mean
  point distance; "eq. 9" in the project's text, the source's tenth equation), Table I metrics.
- :mod:`.checkpoint`: checkpoints as ``state_dict`` plus metadata (config, spec, metrics,
  commit), loaded with ``weights_only=True`` and checked.
- :mod:`.optim`: the learning-rate schedule every training shares.
"""
