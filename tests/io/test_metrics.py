import json

import numpy as np

from smapkit.io.metrics import read_metrics_json, write_metrics_json


def test_metrics_json_atomic_and_strict(tmp_path):
    path = tmp_path / "metrics.json"
    write_metrics_json(path, {"depth": {"abs_rel": np.float32(0.5), "n": np.int64(3),
                                        "bad": float("nan")}, "frames": 4})
    data = json.loads(path.read_text())
    assert data == {"depth": {"abs_rel": 0.5, "n": 3, "bad": None}, "frames": 4}
    assert read_metrics_json(path) == data
    assert [p.name for p in tmp_path.iterdir()] == ["metrics.json"]
