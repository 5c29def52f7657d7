"""Benchmarks behind `loco bench TARGET`: each module has `run(args) -> dict` (the JSON it reports).

Speed is measured here, side by side in one run, never asserted in tests.
"""

TARGETS = {
    "sim": "loco_bench.sim",
    "estimator": "loco_bench.estimator",
    "control": "loco_bench.control",
    "graph": "loco_bench.graph",
    "hil": "loco_bench.hil",
    "period": "loco_bench.period",
    "sweep": "loco_bench.sweep",
    "realtime": "loco_bench.realtime",
    "cdr": "loco_bench.cdr",
}
