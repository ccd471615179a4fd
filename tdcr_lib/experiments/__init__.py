"""The study's machinery, under the notebooks.

- :mod:`.study`: the experiment toolkit: every controller over trajectories and runs in the
  same loop, the paper's numbers, tables with the paper beside ours, targets met or not.
- :mod:`.plots`: the recurring figures (training curves, the paper's tracking panels, error over
  time, against period and payload, obstacles drawn to scale).
- :mod:`.shape_eval`: notebook 02's experiments (the Shape-NODE against the prior, Table I, the
  solvers).
- :mod:`.control_study`, :mod:`.obstacle_study`, :mod:`.camera_study`: the experiments of
  notebooks 03, 04 and 05.
- :mod:`.comparison`: the comparison study's scoring (notebook 06); :mod:`.comparison_study`: its
  runs, targets and figures.
- :mod:`.sweep`: the study's trainings as jobs, through Ray or one after another.
- :mod:`.runner`: ``reproduce``, executing the notebooks in parallel lanes.
- :mod:`.bench`: the speed and memory benchmarks.
- :mod:`.readme`, :mod:`.animation`: the README's generated tables and its animation.
"""
