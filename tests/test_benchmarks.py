"""benchmarks/tables.py: the quick mode of every table runs end to end (real runs through
smapkit.runner.run and a real two-job Hydra multirun sweep), and the JSON / Markdown reports
have the structure the README promises. Values are not checked (tiny inputs)."""
from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

ROOT = Path(__file__).resolve().parents[1]
TABLES = ROOT / "benchmarks" / "tables.py"
STATUSES = {"ok", "unavailable"}  # "failed" would be a bug in a plugin or the harness


def tables(*args: str, cwd: Path) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, str(TABLES), *args], cwd=cwd, capture_output=True, text=True,
                          timeout=1500)


@pytest.fixture(scope="module")
def quick(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("tables")
    done = tables("all", "--quick", "--out", str(out / "results"), "--work", str(out / "work"), cwd=out)
    assert done.returncode == 0, done.stdout[-3000:] + done.stderr[-3000:]
    return out


def _report(folder: Path, name: str) -> tuple[dict, str]:
    result = json.loads((folder / f"tables_{name}_quick.json").read_text())
    for key in ("command", "date", "commit", "machine"):
        assert result[key], key
    assert result["quick"] is True and "cpus" in result["machine"]
    return result, (folder / f"tables_{name}_quick.md").read_text()


def test_mvs_tables_have_every_row_on_every_dataset(quick):
    result, md = _report(quick / "results", "mvs")
    depth, mesh = result["tables"]["mvs_depth"], result["tables"]["mvs_mesh"]
    assert depth["columns"][:4] == ["AbsDiff", "AbsRel", "SqRel", "RMSE"] and "F-score" in mesh["columns"]
    labels = ["planesweep", "prior alone (completer=interp)", "prior alone (completer=spa)", "simplerecon",
              "spa (completer=spa mvs=spa)"]
    datasets = list(dict.fromkeys(r["dataset"] for r in depth["rows"]))
    assert datasets[0] == "synthetic seed 1001"
    assert [r["row"] for r in depth["rows"]] == labels * len(datasets)
    for row in depth["rows"] + mesh["rows"]:
        assert row["status"] in STATUSES, row
        assert "tracker=groundtruth" in row["overrides"]
        if row["status"] == "ok":
            assert set(row["values"]) and all(v is None or isinstance(v, float) for v in row["values"].values())
        else:  # a missing plugin or weights file is a row saying so
            assert row["values"] is None and row["reason"]
    by_label = {r["row"]: r for r in depth["rows"] if r["dataset"] == datasets[0]}
    assert by_label["planesweep"]["status"] == "ok" and by_label["prior alone (completer=interp)"]["status"] == "ok"
    assert 0 < by_label["prior alone (completer=interp)"]["values"]["valid_pred_fraction"] <= 1
    for title in ("## MVS depth", "## MVS mesh", "Command: `python benchmarks/tables.py all --quick"):
        assert title in md
    assert all(label in md for label in labels)


def test_runtime_table_has_the_stage_timings(quick):
    result, md = _report(quick / "results", "runtime")
    row, two_sources = result["tables"]["runtime"]["rows"]
    assert two_sources["row"] == "default, 2 sources" and "mvs.max_sources=2" in two_sources["overrides"]
    assert row["status"] == "ok"
    for key in ("tracking", "mvs", "fusion", "per_frame", "fps", "realtime_factor", "peak_rss_mb"):
        assert row["values"][key] > 0, key
    assert "## Runtime" in md and "real-time factor" in md


def test_ablation_collects_the_two_sweep_jobs(quick):
    result, md = _report(quick / "results", "ablation")
    rows = result["runs"]
    assert [r["swept"] for r in rows] == [["mvs.num_planes=12"], ["mvs.num_planes=16"]]
    assert all(r["status"] == "ok" and r["metrics"]["depth"]["abs_rel"] > 0 for r in rows)
    assert "mvs.num_planes=12" in md and "mvs.num_planes=16" in md


def test_ablation_of_a_folder_with_a_failed_job_reports_it(quick, tmp_path):
    """Two copies of a real quick run as a sweep, one without metrics.json: both rows, one failed."""
    run = quick / "work" / "mvs" / "synthetic_seed_1001" / "planesweep"
    sweep = tmp_path / "multirun"
    for job, planes in ((0, 12), (1, 16)):
        dst = sweep / f"{job}_mvs.num_planes={planes}"
        shutil.copytree(run, dst)
        overrides = yaml.safe_load((dst / ".hydra" / "overrides.yaml").read_text())
        overrides = [o for o in overrides if not o.startswith("mvs.num_planes=")] + [f"mvs.num_planes={planes}"]
        (dst / ".hydra" / "overrides.yaml").write_text(yaml.safe_dump(overrides))
    (sweep / "1_mvs.num_planes=16" / "metrics.json").unlink()
    done = tables("ablation", "--sweep", str(sweep), "--out", str(tmp_path / "out"), cwd=tmp_path)
    assert done.returncode == 0, done.stderr
    result = json.loads((tmp_path / "out" / "tables_ablation.json").read_text())
    assert [(r["swept"], r["status"]) for r in result["runs"]] == [(["mvs.num_planes=12"], "ok"),
                                                                  (["mvs.num_planes=16"], "failed")]
    assert "no metrics.json" in (tmp_path / "out" / "tables_ablation.md").read_text()
    empty = tables("ablation", "--sweep", str(tmp_path / "out"), "--out", str(tmp_path / "out2"), cwd=tmp_path)
    assert empty.returncode == 2 and "no job folders" in empty.stderr
