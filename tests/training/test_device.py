"""The prepared GPU training recipe, run on the CPU at toy size."""
from __future__ import annotations

import json

import pytest
import torch

from smapkit.training.device import main

_TOY = ["--device", "cpu", "--minutes", "0.02", "--total-minutes", "0", "--scenes", "2", "--val-scenes", "1", "--frames-per-scene", "24",
        "--width", "96", "--height", "64", "--val-tuples", "2", "--batch-size", "2", "--loader-workers", "0",
        "--render-workers", "1", "--train-sources", "2", "--override", "data.num_sources=2",
        "--override", "train.bn_recalibration_batches=0"]


def test_the_recipe_renders_trains_on_a_budget_and_reports(tmp_path):
    out, data = tmp_path / "out", tmp_path / "data"
    assert main(["--out", str(out), "--data", str(data), *_TOY]) == 0
    report = json.loads((out / "report.json").read_text())
    assert report["steps"] >= 1 and report["training_steps_s"] >= 0.02 * 60
    assert report["validation_initial"]["step"] == 0
    assert report["validation_final"]["step"] == report["steps"]
    assert report["candidate_step"] in (0, report["steps"])
    assert {"train", "val"} == set(report["data"]) and report["data"]["val"]["seed"] == 500
    blob = torch.load(out / "spa_candidate.pt", map_location="cpu", weights_only=False)
    assert {"completion", "mvs"} <= set(blob["modules"])
    assert (out / "history.json").is_file() and (out / "device_training.log").is_file()
    # a second call reuses the rendered sets and starts a fresh schedule
    assert main(["--out", str(out), "--data", str(data), *_TOY]) == 0
    again = json.loads((out / "report.json").read_text())
    assert again["data"]["train"]["seconds"] < report["data"]["train"]["seconds"]
    assert again["validation_initial"]["step"] == 0


@pytest.mark.skipif(torch.cuda.is_available(), reason="this machine has CUDA")
def test_without_cuda_it_says_so_in_one_line(tmp_path, capsys):
    assert main(["--out", str(tmp_path / "out"), "--data", str(tmp_path / "data")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "no CUDA device" in err[0]


def test_no_training_starts_when_rendering_left_no_time(tmp_path, capsys):
    args = [*_TOY, "--total-minutes", "0.001", "--reserve-minutes", "0"]
    assert main(["--out", str(tmp_path / "out"), "--data", str(tmp_path / "data"), *args]) == 2
    assert "no time is left to train" in capsys.readouterr().err
