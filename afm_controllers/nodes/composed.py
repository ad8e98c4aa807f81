"""``afm-closed-loop``: stage, reference, controller and inverse filter in one process.

The four nodes of the closed loop composed on one ``SingleThreadedExecutor``
(the intra-process mode of the brief: no inter-process hops, same topics, same
parameter file -- each node reads its own section).  Run:
``afm-closed-loop --ros-args --params-file config/closed_loop.yaml``.
"""

from __future__ import annotations

import sys

import rclpy
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor

from afm_controllers.nodes.controller import ControllerNode
from afm_controllers.nodes.inverse_filter import InverseFilterNode
from afm_controllers.nodes.reference import ReferenceNode
from afm_stage_sim.nodes.params import ConfigurationError
from afm_stage_sim.nodes.stage_sim import StageSimNode

__all__ = ['main']


def main(args=None) -> int:
    """Run the composed loop until SIGINT; exit 2 on unusable parameters."""
    rclpy.init(args=args)
    nodes = []
    try:
        # Downstream nodes first, so the stage's first measurement finds them.
        for factory in (InverseFilterNode, ControllerNode, ReferenceNode, StageSimNode):
            nodes.append(factory())
        executor = SingleThreadedExecutor()
        for node in nodes:
            executor.add_node(node)
        executor.spin()
    except ConfigurationError as err:
        print(f'afm-closed-loop: error: {err}', file=sys.stderr)
        return 2
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        for node in nodes:
            node.destroy_node()
        rclpy.try_shutdown()
    return 0


if __name__ == '__main__':
    sys.exit(main())
