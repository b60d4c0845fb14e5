"""Several nodes of config/graph.yaml in one process, on one executor.

``python -m edcc_ros.nodes.compose sim_device virtual_environment passivation --ros-args ...``
runs the named nodes (graph.yaml names) exactly as their own executables would (same
parameters, signals, clean shutdown), but messages between them stay in this process
(Fast DDS intra-process delivery), which saves the cross-process wake-ups of a hop
(docs/performance.md).
"""

from __future__ import annotations

import sys

from edcc_ros.runtime.graph import load_graph
from edcc_ros.nodes.common import run


def main(args: list[str] | None = None) -> int:
    argv = list(sys.argv if args is None else args)
    split = argv.index('--ros-args') if '--ros-args' in argv else len(argv)
    names, ros_args = argv[1:split], argv[split:]
    specs = {s.name: s for hw in (False, True) for s in load_graph(hardware=hw)}
    unknown = [n for n in names if n not in specs]
    if not names or unknown:
        print(f'usage: compose NODE... [--ros-args ...]; nodes: {", ".join(specs)}'
              + (f'; unknown: {", ".join(unknown)}' if unknown else ''), file=sys.stderr)
        return 2
    return run([specs[n].load_class() for n in names], [argv[0], *ros_args])


if __name__ == '__main__':
    sys.exit(main())
