"""Robustness sweeps: many offline closed loops on a Dask cluster, metrics streamed to JSONL.

spec:   the sweep file (base scenario + factors) and its expansion into cases
case:   one case: the offline closed loop and its robustness metrics (what a worker runs)
store:  DIR/results.jsonl, one flushed line per finished case
engine: the Dask client (a LocalCluster by default, or --scheduler), streaming, resume
report: DIR/report.md and DIR/plots/ per controller kind, the worst cases as scenario files
"""
