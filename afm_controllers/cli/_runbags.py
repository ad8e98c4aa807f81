"""Open-loop runs written as bags and read back, for the command lines that identify from them."""

from __future__ import annotations

import os
from typing import Any, Callable, Dict, Mapping

import numpy as np

__all__ = ['Recorder', 'bag_recorder']

#: ``record(name, arrays)`` -> the ``time``, ``field`` and ``measurement`` read back.
Recorder = Callable[[str, Dict[str, np.ndarray]], Dict[str, np.ndarray]]


def bag_recorder(folder: str, stage_params: Mapping[str, Any]) -> Recorder:
    """Return ``record(name, arrays)``: write the run as bag ``folder/name``, read it back.

    The bag carries the stage's parameters (``/stage_sim``), so the actuator that
    turns its displacement into polarization can be recovered from the bag
    alone; what identification then uses is what an independent reader sees.
    """
    from afm_msgs_py.bag.runs import read_run, write_run
    from afm_msgs_py.parameters import format_parameter_file

    text = format_parameter_file('stage_sim', dict(stage_params))

    def record(name: str, arrays: Dict[str, np.ndarray]) -> Dict[str, np.ndarray]:
        path = os.path.join(folder, name)
        write_run(path, arrays, {'/stage_sim': text},
                  {'stage_sim': {'steps': len(arrays['time']), 'engine': 'offline'}})
        run = read_run(path)
        return {'time': run.time, 'field': run.field, 'measurement': run.measurement}

    return record
