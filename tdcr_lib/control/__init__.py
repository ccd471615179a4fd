"""Control: the policies, the classical baselines and the closed loop.

- :mod:`.control_node`: the Control-NODE, paper eqs. (11)-(12) (the policy as a neural ODE in
  time, rolled through the frozen Shape-NODE over an M-step horizon, and the MPC-fashion
  ``Loss_2``; "eq. 13" in the project's text and issues), and its training.
- :mod:`.control_lab`: the lab policy's training through the randomised lab actuation.
- :mod:`.control_obstacle`: the obstacle policy: the paper's binary term and the differentiable
  clearance term added to ``Loss_2``.
- :mod:`.controllers`: the classical Jacobian controllers (open loop ``J+ dx``, resolved rate,
  feed-forward, lag-compensated, null-space obstacle avoidance).
- :mod:`.trajectories`: the paper's circle, square, S-shape and ellipse, the helix, the unseen ones.
- :mod:`.tracking`: ``track()``, the closed loop, and its error and clearance metrics.
"""
