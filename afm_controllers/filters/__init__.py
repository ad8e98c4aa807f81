"""Between the controller and the stage, and what drives the loop.

``inverse_filter`` the model inverse, linear scaling or none (Figure 5.3);
``adaptive`` and ``adaptive_loop`` the filter that re-identifies itself (Chapter 8);
``reference`` the trajectories.  Imports :mod:`afm_controllers.design` at most.
"""
