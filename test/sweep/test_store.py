"""results.jsonl: whole lines or nothing; a line torn by a killed driver is dropped and its case reruns."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from loco_analysis.jsonsafe import json_safe
from loco_sweep.store import ResultsStore, StoreError


def test_records_round_trip_and_the_last_one_wins(tmp_path):
    path = tmp_path / "results.jsonl"
    with ResultsStore(path) as store:
        store.append({"id": "a", "value": 1.5})
        store.append({"id": "b", "value": np.float64(2.0), "array": np.arange(3), "flag": np.bool_(True)})
        store.append({"id": "a", "value": 3.0})
    assert path.read_text().count("\n") == 3
    records = ResultsStore(path).load()
    assert records == {"a": {"id": "a", "value": 3.0}, "b": {"id": "b", "value": 2.0, "array": [0, 1, 2], "flag": True}}


def test_a_torn_last_line_is_dropped_from_the_file(tmp_path):
    path = tmp_path / "results.jsonl"
    with ResultsStore(path) as store:
        store.append({"id": "a"})
    with open(path, "ab") as handle:
        handle.write(b'{"id": "b", "metr')  # the driver died mid-line
    store = ResultsStore(path)
    assert list(store.load()) == ["a"]
    assert path.read_bytes() == b'{"id":"a"}\n'
    store.append({"id": "b"})
    store.close()
    assert list(ResultsStore(path).load()) == ["a", "b"]


def test_a_corrupt_line_in_the_middle_is_a_one_line_error(tmp_path):
    path = tmp_path / "results.jsonl"
    path.write_text('{"id": "a"}\nnot json\n{"id": "b"}\n')
    with pytest.raises(StoreError, match=r"results.jsonl:2: not a JSON line"):
        ResultsStore(path).load()


def test_non_finite_numbers_become_null():
    assert json_safe({"x": math.inf, "y": [np.nan, 1.0]}) == {"x": None, "y": [None, 1.0]}
    json.dumps(json_safe({"x": np.float32(np.inf)}), allow_nan=False)
