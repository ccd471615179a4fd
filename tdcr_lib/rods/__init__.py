"""The rod models: what a tendon-driven continuum robot is, and the two models of its shape.

- :mod:`.spec`: ``RobotSpec`` (geometry, action bounds, material, tendons, loading) and
  ``check_actions``, the one check every model's input goes through.
- :mod:`.shape`: ``Shape``, the batch of backbone shapes (points, frames, arc length) that
  every model returns.
- :mod:`.prior`: the kinematic Cosserat prior, paper eqs. (1)-(3): ``T' = T [xi]`` with
  constant curvature per segment, in closed form and as the masked ODE the Shape-NODE starts from.
- :mod:`.differences`: the central-difference stencil in the actions that every Jacobian by
  differences (the laws', the safety layer's, the fitted Jacobian's training data) is taken on.
- :mod:`.truth`, :mod:`._rod_kernel`: the tendon-mechanics Cosserat rod (gravity, payload,
  tendon friction and coupling) solved by shooting, the "truth robot" every experiment runs on
  (``../shared/physics-notes.md`` in the team's notes; notebook 01).
"""
