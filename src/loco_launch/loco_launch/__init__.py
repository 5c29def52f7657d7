"""The node graph's launcher (`graph`: one process per node or composed, lock-step or real time, SIL or HIL), the
live readers of a running graph (`live`) and the ROS run-time environment (`runtime`). A package of its own, not
part of the command: the benchmarks drive the graph too, and nothing may import loco_cli."""
