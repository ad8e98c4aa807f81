"""afm_msgs_py: the topic contract of the afm_stage graph and message helpers.

:mod:`.topics` names every topic with its ``common_interfaces`` type, field
meanings, SI units and QoS; :mod:`.convert` builds and reads those messages.
Must not import ``afm_stage_sim`` or ``afm_controllers``.
"""
