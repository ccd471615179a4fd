"""The study's machinery, under the notebooks.

- :mod:`.study`: the experiment toolkit: every controller over trajectories and runs in the
  same loop, the paper's numbers, tables with the paper beside ours, targets met or not.
- :mod:`.plots`: the recurring figures (training curves, the paper's tracking panels, error over
  time, against period and payload, obstacles drawn to scale).
- :mod:`.comparison`: the comparison study's scoring (notebook 06).
- :mod:`.sweep`: the study's trainings as jobs, through Ray or one after another.
- :mod:`.runner`: ``reproduce``, executing the notebooks in order.
- :mod:`.bench`: the speed and memory benchmarks.
- :mod:`.readme`, :mod:`.animation`: the README's generated tables and its animation.
"""
