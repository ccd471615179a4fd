"""Robots: the interface every experiment drives, and the robots behind it.

- :mod:`.robot`: ``Robot`` and ``Observation`` (what a controller sees), ``SimRobot`` (the truth
  rod as a robot, in a regime).
- :mod:`.regime`: ``Regime.paper()`` (the paper's quasi-static robot) and ``Regime.lab()`` (servo
  lag and speed limits, backlash, a late camera frame, lost frames, calibration error).
- :mod:`.obstacles`: spheres and vertical posts, signed distances, the body's clearance.
- :mod:`.tip_filter`: ``TipFilter``, each tracked tip weighted by the tracker's own noise
  estimate against a shape model's tip (a measurement layer in front of every controller).
- :mod:`.sim`: the PyBullet digital twin with a rendered camera and an ArUco marker on the tip.
- :mod:`.hardware`: the real rig: camera, ArUco tip tracking, tendon motors over serial, the
  safety layer that stops the motors on any error (``tdcr_lib.hardware`` still imports it).
"""
