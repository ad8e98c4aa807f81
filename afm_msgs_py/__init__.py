"""afm_msgs_py: what every node of the afm_stage graph shares.

:mod:`.topics` names every topic with its ``common_interfaces`` type, field
meanings, SI units and QoS; :mod:`.convert` builds and reads those messages;
:mod:`.parameters` is the generic parameter spec and the parameter-file
writer; :mod:`.ros` the rclpy plumbing of every node; :mod:`.bag` the MCAP
bag I/O (no rclpy), with the :mod:`.nodes` (recorder, replay) and the
:mod:`.cli` (``afm-bag``) over it.  Must not import ``afm_stage_sim`` or
``afm_controllers``.
"""
