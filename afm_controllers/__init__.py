"""afm_controllers: PI / H2 / H-infinity control of the virtual AFM stage (no ROS imports).

:mod:`.pi` (the laws of thesis Section 5.1), :mod:`.robust` (Chapter 6
design with python-control + slycot), :mod:`.statespace` (the discrete-time
recursion a node runs), :mod:`.inverse_filter` (model inverse, linear scaling
or none, Figure 5.3), :mod:`.reference` (trajectories), :mod:`.loop` (the
offline closed-loop engine), :mod:`.schema` (the nodes' parameters); the
:mod:`.nodes`, :mod:`.cli` and :mod:`.bench` front ends.
"""
