"""afm_controllers: PI / H2 / H-infinity control of the virtual AFM stage (no ROS imports).

In layers, each a subpackage (docs/architecture.md):

* :mod:`.design`: the control laws and their synthesis -- ``pi`` (thesis Section 5.1),
  ``robust`` and ``_synth`` (Chapter 6, python-control and slycot), ``weights``,
  ``statespace`` (the recursion a node runs), ``margins`` (the sampled loop's margins);
* :mod:`.filters`: between the controller and the stage, and what drives the loop --
  ``inverse_filter`` (Figure 5.3), ``adaptive`` and ``adaptive_loop`` (Chapter 8),
  ``reference``;
* :mod:`.loop`: the offline engines and their figures -- ``loop`` (Figure 6.1),
  ``loop_kernel`` (the same loop compiled), ``open_loop`` (Chapter 7), ``engine`` (a
  parameter file's loop), ``metrics``;
* :mod:`.study`: sweeps over loops -- ``sweep``, ``sweep_cluster``, ``sweep_store``,
  ``sweep_report``;
* :mod:`.scan`: the virtual AFM scan, two of those loops side by side;
* beside them :mod:`.schema` (the nodes' parameters), :mod:`.design_cache`,
  :mod:`.plots`, :mod:`.warm`, :mod:`.errors`; and the front ends :mod:`.nodes`,
  :mod:`.cli`, :mod:`.bench`.
"""
