"""``afm-scan-graph``: the virtual scan's nodes composed in one process.

Each axis's ``inverse_filter``, ``controller`` (unless the drive is open loop) and
``stage_sim`` in its namespace (``/x``, ``/y``; ``/z`` with the z loop) and the
``scanner``, on one ``SingleThreadedExecutor``, each reading its section of the graph's
parameter file (``afm-scan --graph-params FILE --composed``, what
``scripts/launch_scan.sh --composed`` writes and starts).  The nodes are today's
executables' own classes; the per-step topics between them go by the local bus of
:mod:`afm_controllers.nodes.composed` (direct calls, drained in batches) and out on DDS
only while something outside subscribes; ``--record BAG`` records every topic the nodes
publish (but ``/clock``) from inside the process through a spool.  The scanner takes
the stages' static gains from the stages themselves.  The process ends when every
stage has ended its run (``run.duration``), or on SIGINT, and the bag is finalized
either way; ``afm-scan --bag`` forms the image, equal to the offline engine's.

Run: ``afm-scan-graph [--record BAG] --ros-args --params-file GRAPH``.
"""

from __future__ import annotations

import sys
from typing import Dict, List, Optional

from rclpy.node import Node

from afm_controllers.nodes.composed import (LocalBus, publish_when_heard, run_composed,
                                            take_option)
from afm_controllers.nodes.controller import ControllerNode
from afm_controllers.nodes.inverse_filter import InverseFilterNode
from afm_controllers.nodes.scanner import ScannerNode
from afm_msgs_py import topics
from afm_msgs_py.ros.node import ConfigurationError
from afm_stage_sim.errors import AfmStageError
from afm_stage_sim.io.parameter_file import load_parameter_file
from afm_stage_sim.nodes.stage_sim import StageSimNode

__all__ = ['main', 'run_scan_graph', 'local_topics']

#: Per-step topics of each axis, relative to its namespace.
_AXIS_TOPICS = (topics.MEASUREMENT, topics.TRUTH, topics.REFERENCE, topics.COMMAND,
                topics.FIELD_COMMAND)
#: Not recorded: the loop's own time (the stamps carry it) and rclpy's housekeeping.
_NOT_RECORDED = ('/clock', '/rosout', '/parameter_events')


def local_topics(axes: List[str], mode: str = 'contact') -> List[str]:
    """Return the fully qualified per-step topics the local bus carries for ``axes``.

    ``mode``: the z loop's (``scan.mode``), whose lever reading the tube's controller holds.
    """
    names = [f'/{axis}/{spec.name}' for axis in axes for spec in _AXIS_TOPICS]
    if 'z' in axes:
        names.append(f'/z/{topics.LEVER_READING[mode].name}')
    return names


def _type_name(pub) -> str:
    cls = pub.msg_type
    return f'{cls.__module__.split(".")[0]}/msg/{cls.__name__}'


def _graph_file(argv: List[str]) -> str:
    if '--params-file' not in argv or argv.index('--params-file') + 1 >= len(argv):
        raise ConfigurationError('give the graph\'s parameter file: --ros-args --params-file '
                                 'GRAPH (afm-scan --graph-params GRAPH --composed)')
    return argv[argv.index('--params-file') + 1]


def _mode(sections: Dict[str, Dict[str, object]]) -> str:
    """Return the graph's ``scan.mode`` (contact when not given), or refuse an unknown one."""
    mode = str(sections.get('/scanner', {}).get('scan.mode', 'contact'))
    if mode not in topics.LEVER_READING:
        raise ConfigurationError(f'scan.mode must be one of {", ".join(topics.LEVER_READING)}, '
                                 f'got {mode!r}')
    return mode


def _build(sections: Dict[str, Dict[str, object]]) -> List[Node]:
    """Return the nodes the graph file names, downstream first, the scanner last."""
    axes = [axis for axis in ('x', 'y', 'z') if f'/{axis}/stage_sim' in sections]
    if '/scanner' not in sections or not {'x', 'y'} <= set(axes):
        raise ConfigurationError('the graph file needs /scanner, /x/stage_sim and '
                                 '/y/stage_sim sections (afm-scan --graph-params --composed)')
    lever = topics.LEVER_READING[_mode(sections)]
    nodes: List[Node] = []
    for axis in axes:
        nodes.append(InverseFilterNode(namespace=axis))
        if f'/{axis}/controller' in sections:
            # The tube's controller holds the lever's reading, not the tube's position
            # (the remapping launch_scan.sh gives its process).
            remap = f'{topics.MEASUREMENT.name}:={lever.name}'
            nodes.append(ControllerNode(namespace=axis, cli_args=(
                ['--ros-args', '-r', remap] if axis == 'z' else None)))
    stages = [StageSimNode(namespace=axis) for axis in axes]
    gains = {axis: stage.stage.actuator.static_gain for axis, stage in zip(axes, stages)}
    return nodes + stages + [ScannerNode(stage_gains=gains)]


def main(args=None) -> int:
    """Run the composed scan until every stage has ended its run; exit 2 on bad input."""
    argv = list(sys.argv[1:] if args is None else args)
    try:
        record = take_option(argv, '--record')
        sections = load_parameter_file(_graph_file(argv))
    except (ConfigurationError, AfmStageError) as err:
        print(f'afm-scan-graph: error: {err}', file=sys.stderr)
        return 2
    return run_scan_graph(sections, argv, record)


def run_scan_graph(sections: Dict[str, Dict[str, object]], argv: List[str],
                   record: Optional[str], prog: str = 'afm-scan-graph') -> int:
    """Run the nodes of a graph file's ``sections`` in this process; return the status.

    ``argv`` holds the ROS arguments (``--ros-args --params-file GRAPH``); ``record``
    the bag folder to record into, or ``None``.  Also how ``afm-scan --record`` runs a
    scan on the graph without a second process.
    """

    def stages(nodes: List[Node]) -> List[StageSimNode]:
        return [n for n in nodes if isinstance(n, StageSimNode)]

    def wire(nodes: List[Node]) -> None:
        names = local_topics([n.get_namespace().strip('/') for n in stages(nodes)],
                             _mode(sections))
        publish_when_heard(nodes, names=names + ['/clock'])
        LocalBus(nodes[0], topics=names).attach(nodes)

    def recorded(nodes: List[Node]) -> Dict[str, str]:
        return {pub.topic_name: _type_name(pub) for node in nodes for pub in node.publishers
                if pub.topic_name not in _NOT_RECORDED}
    # Each stage ends its run on its own; the scan is over when all have.
    return run_composed(prog, argv, lambda: _build(sections), wire, record=record,
                        recorded=recorded,
                        finished=lambda nodes: all(s.run_finished for s in stages(nodes)))


if __name__ == '__main__':
    sys.exit(main())
