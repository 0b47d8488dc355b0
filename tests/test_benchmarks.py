"""benchmarks/tables.py: the quick mode of every table runs end to end (real runs through
smapkit.mapping.runner.run and a real two-job Hydra multirun sweep), the JSON / Markdown reports have
the structure the README promises and link pictures that exist; values are checked where tiny
inputs still bound them (fractions, the ATE of a tracked sequence, Sim3 for monocular rows).
The mapping table's averaging, row choice and ``--rows`` merging are checked on their own.

The default suite runs the quick runtime and ablation tables (``quick``, about 40 s); the quick
MVS and mapping tables (``quick_all``, ``tables.py all --quick``, about 3 min of runs whose
paths the CLI and benchmark tests cover one by one) are marked slow."""
from __future__ import annotations

import json
import re
import shutil
import subprocess
import sys
from pathlib import Path

import importlib.util

import pytest
import yaml

ROOT = Path(__file__).resolve().parents[1]
TABLES = ROOT / "benchmarks" / "tables.py"
SHIPPED = ("spa.pt", "simplerecon.pt", "spa_fine_full.pt")   # weights/ ships these (and weights/ablations/*.pt, benchmarks/ablation_weights.py)


def assert_ran(row: dict) -> None:
    """A row is "ok"; "unavailable" only for the documented reason, a weights file that is not
    trained yet (an ablation preset under weights/ablations/). Anything else (a broken weights
    file, a plugin or harness error, a row of shipped weights that did not run) fails."""
    if row["status"] == "ok":
        return
    assert row["status"] == "unavailable" and row["reason"].startswith("weights not trained: "), row
    missing = Path(re.search(r"weights file (.+?) not found", row["reason"])[1])
    assert missing.parent.name == "ablations" and not missing.is_file(), row


def test_the_network_rows_weights_ship():
    assert all((ROOT / "weights" / name).is_file() for name in SHIPPED)


def tables(*args: str, cwd: Path) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, str(TABLES), *args], cwd=cwd, capture_output=True, text=True,
                          timeout=1500)


SHARED_HOLOLENS = ROOT.parent / "shared" / "data" / "hololens_office"


def _quick_tables(out: Path, *names: str) -> Path:
    for name in names:
        done = tables(name, "--quick", "--out", str(out / "results"), "--work", str(out / "work"), cwd=out)
        assert done.returncode == 0, done.stdout[-3000:] + done.stderr[-3000:]
    return out


@pytest.fixture(scope="module")
def quick(tmp_path_factory) -> Path:
    """The quick runtime and ablation tables."""
    return _quick_tables(tmp_path_factory.mktemp("tables"), "runtime", "ablation")


@pytest.fixture(scope="module")
def quick_all(tmp_path_factory) -> Path:
    """Every quick table, as the README's one command makes them (slow tests only)."""
    return _quick_tables(tmp_path_factory.mktemp("tables_all"), "all")


def _report(folder: Path, name: str) -> tuple[dict, str]:
    result = json.loads((folder / f"tables_{name}_quick.json").read_text())
    for key in ("command", "date", "commit", "machine"):
        assert result[key], key
    assert result["quick"] is True and "cpus" in result["machine"]
    return result, (folder / f"tables_{name}_quick.md").read_text()


@pytest.mark.slow
def test_mvs_tables_have_every_row_on_every_dataset(quick_all):
    result, md = _report(quick_all / "results", "mvs")
    depth, mesh = result["tables"]["mvs_depth"], result["tables"]["mvs_mesh"]
    assert depth["columns"][:4] == ["AbsDiff", "AbsRel", "SqRel", "RMSE"] and "F-score" in mesh["columns"]
    labels = ["planesweep", "prior alone (completer=interp)", "prior alone (completer=spa)", "simplerecon",
              "spa (completer=spa mvs=spa)", "spa + full-size fine stage (mvs=spa_fine)",
              "spa + photometric check (mvs=spa_checked, the default)",
              "spa adapted (python -m smapkit.adapt, 5 steps)"]
    datasets = list(dict.fromkeys(r["dataset"] for r in depth["rows"]))
    assert datasets[0] == "synthetic seed 1001"
    real = [labels[0], labels[6]]     # quick: the real frames get the classical peer and the default only
    assert [r["row"] for r in depth["rows"]] == labels + (real if "hololens_office" in datasets else [])
    assert datasets[1:] == (["hololens_office"] if SHARED_HOLOLENS.is_dir() else [])
    for row in depth["rows"] + mesh["rows"]:
        assert_ran(row)   # every quick row uses shipped weights: all are "ok"
        assert "tracker=groundtruth" in row["overrides"]
        if row["status"] == "ok":
            assert set(row["values"]) and all(v is None or isinstance(v, float) for v in row["values"].values())
        else:  # an untrained weights file is a row saying so
            assert row["values"] is None and row["reason"]
    by_label = {r["row"]: r for r in depth["rows"] if r["dataset"] == datasets[0]}
    assert by_label["planesweep"]["status"] == "ok" and by_label["prior alone (completer=interp)"]["status"] == "ok"
    assert 0 < by_label["prior alone (completer=interp)"]["values"]["valid_pred_fraction"] <= 1
    for title in ("## MVS depth", "## MVS mesh", "Command: `python benchmarks/tables.py all --quick"):
        assert title in md
    assert all(label in md for label in labels)


def _linked_pictures(folder: Path, md: str, name: str) -> list[str]:
    links = re.findall(r"!\[[^\]]*\]\(([^)]+)\)", md)
    for link in links:
        assert link.startswith(f"{name}_quick/") and (folder / link).stat().st_size > 1000, link
    return links


@pytest.mark.slow
def test_mvs_report_links_depth_panels_and_fixed_view_meshes(quick_all):
    result, md = _report(quick_all / "results", "mvs")
    links = _linked_pictures(quick_all / "results", md, "mvs")
    ok = [r for r in result["runs"] if r["status"] == "ok"]
    assert ok and all({"depth", "mesh"} <= set(r["pictures"]) for r in ok)
    assert set(result["pictures"]) >= {"synthetic seed 1001"}   # the scene's GT mesh from the same viewpoint
    assert result["pictures"]["synthetic seed 1001"]["gt_mesh"] in links and "## Pictures" in md


@pytest.mark.slow
def test_mapping_table_scores_vio_and_monocular_runs(quick_all):
    result, md = _report(quick_all / "results", "mapping")
    assert result["settings"]["depth_cap_m"] == 3.0 and result["settings"]["runs"] == 2
    assert min(result["settings"]["seeds"]) >= 1000
    keys = ["vio_planesweep", "vo_planesweep", "baseline", "ours", "ours_checked", "ours_mono"]
    agg = {e["key"]: e for e in result["aggregated"]}
    assert list(agg) == keys and all(e["difficulty"] == "medium" for e in agg.values())
    assert [agg[k]["total"] for k in keys] == [2, 2, 1, 1, 1, 1]   # quick: the network rows run once
    runs = result["runs"]
    assert len(runs) == 8
    for r in runs:
        assert_ran(r)
    assert {"tracker=gtsam_vio", "completer=spa", "mvs=spa"} <= set({r["key"]: r["overrides"] for r in runs}["ours"])
    for r in runs:
        assert "evaluation.depth_max=3" in r["overrides"] and f"seed={r['run']}" in r["overrides"]
    # (alignment, ATE limit m, AbsRel limit) on the quick medium seed-1001 sequence, 3 m cap:
    # vio_planesweep measured ATE 0.097 m, AbsRel 0.239 / 0.242 (runs 0 / 1); limits 0.15 m, 0.30
    # vo_planesweep measured ATE 0.012 m (Sim3), AbsRel 0.078 / 0.081; limits 0.03 m, 0.12
    limits = {"vio_planesweep": ("se3", 0.15, 0.30), "vo_planesweep": ("sim3", 0.03, 0.12)}
    for key, (align, max_ate, max_abs_rel) in limits.items():
        mine = [r for r in runs if r["key"] == key and r["status"] == "ok"]
        assert mine, (key, [r.get("reason") for r in runs if r["key"] == key])
        for r in mine:
            m = r["metrics"]
            assert m["trajectory"]["align"] == align and 0 < m["trajectory"]["ate_rmse_m"] < max_ate, m["trajectory"]
            assert {"depth", "depth_fused", "mesh"} <= set(m)
            assert 0 < m["depth"]["abs_rel"] < max_abs_rel and 0 <= m["mesh"]["fscore"] <= 1, m["depth"]
        values = agg[key]["values"]
        ate = [r["metrics"]["trajectory"]["ate_rmse_m"] for r in mine]
        assert values["trajectory"]["ate_rmse_m"] == pytest.approx(sum(ate) / len(ate))
        assert agg[key]["ok"] == len(mine) and set(values) == {"depth", "depth_fused", "mesh", "trajectory"}
    for e in agg.values():
        assert_ran(e)
        if e["values"] is None:   # a row whose weights are not trained says so
            assert e["reason"] and f"{e['row']} | 0/1 | unavailable" in md
    for title in ("## Mapping system", "(fused)", "ATE (m)", "within 3 m", "### Against the paper's pattern"):
        assert title in md
    links = _linked_pictures(quick_all / "results", md, "mapping")
    assert any(link.endswith("_trajectory.png") for link in links)
    assert any(link.endswith("_depth.png") for link in links) and any(link.endswith("_mesh.png") for link in links)


def _module(monkeypatch, name: str):
    monkeypatch.syspath_prepend(str(ROOT / "benchmarks"))
    spec = importlib.util.spec_from_file_location(name, ROOT / "benchmarks" / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    monkeypatch.setitem(sys.modules, name, module)   # a dataclass looks its module up there
    spec.loader.exec_module(module)
    return module


def _run(row: str, difficulty: str, seed: int, run: int, ate: float | None, status: str = "ok") -> dict:
    out = {"row": row, "key": row, "dataset": f"{difficulty} seed {seed}", "difficulty": difficulty, "seed": seed,
           "run": run, "status": status, "overrides": [], "reason": None if status == "ok" else "lost"}
    if status == "ok":
        out["metrics"] = {"trajectory": {"ate_rmse_m": ate}, "depth": {"abs_rel": ate * 10}}
    return out


def test_mapping_average_is_over_runs_then_seeds_and_skips_failed_runs(monkeypatch):
    mapping = _module(monkeypatch, "table_mapping")
    runs = [_run("a", "easy", 1001, 0, 0.1), _run("a", "easy", 1001, 1, 0.3),
            _run("a", "easy", 1002, 0, 0.5), _run("a", "easy", 1002, 1, None, "failed"),
            _run("a", "hard", 1001, 0, None, "failed"),
            _run("b", "easy", 1001, 0, None, "unavailable"), _run("b", "hard", 1001, 0, None, "unavailable")]
    specs = [mapping.RowSpec("a", "a"), mapping.RowSpec("b", "b", network=True)]
    agg = {(e["row"], e["difficulty"]): e for e in mapping.aggregate(runs, specs)}
    easy = agg[("a", "easy")]
    assert (easy["ok"], easy["total"]) == (3, 4)
    assert easy["values"]["trajectory"]["ate_rmse_m"] == pytest.approx((0.2 + 0.5) / 2)   # not (0.1+0.3+0.5)/3
    assert easy["values"]["depth"]["abs_rel"] == pytest.approx(3.5)
    assert agg[("a", "hard")]["values"] is None and agg[("a", "hard")]["status"] == "failed"
    assert agg[("a", "average")]["status"] == "incomplete" and "hard: failed" in agg[("a", "average")]["reason"]
    assert agg[("b", "easy")]["status"] == "unavailable" and agg[("b", "easy")]["reason"] == "lost"
    _, lines = mapping.mapping_report(runs, specs, {"seeds": [1001, 1002], "difficulties": ["easy", "hard"], "runs": 2,
                                                 "duration_s": 6.0, "width": 320, "height": 240, "depth_cap_m": 3.0})
    md = "\n".join(lines)
    assert "| b | 0/1 | unavailable: lost |" in md and "| a | 0/1 | failed: lost |" in md
    assert "ours vs baseline cannot be compared yet" in md


def test_rows_choice_and_merge(monkeypatch):
    runs_mod = _module(monkeypatch, "table_runs")
    specs = [runs_mod.RowSpec("p", "P"), runs_mod.RowSpec("n", "N", network=True), runs_mod.RowSpec("m", "M", network=True)]
    assert [s.key for s in runs_mod.select_rows(specs, "networks")] == ["n", "m"]
    assert [s.key for s in runs_mod.select_rows(specs, "classical,m")] == ["p", "m"]
    assert [s.key for s in runs_mod.select_rows(specs, None)] == ["p", "n", "m"]
    from smapkit.core.errors import SmapkitError
    with pytest.raises(SmapkitError, match="unknown row 'spa'.*m, n, p"):
        runs_mod.select_rows(specs, "spa")
    with pytest.raises(SmapkitError, match="m given more than once"):
        runs_mod.select_rows(specs, "m,p,m")
    old = [{"dataset": "d", "row": "P", "v": 1}, {"dataset": "d", "row": "N", "v": 1}]
    merged = runs_mod.merge_runs(old, [{"dataset": "d", "row": "N", "v": 2}, {"dataset": "e", "row": "N", "v": 3}])
    assert [(r["dataset"], r["row"], r["v"]) for r in merged] == [("d", "P", 1), ("d", "N", 2), ("e", "N", 3)]
    rows = [{"dataset": "d", "row": "P", "difficulty": "easy", "seed": 1001, "run": 1, "status": "ok"}]
    missing = runs_mod.not_run_rows(rows, specs, "mapping")   # rows never made say how to make them
    assert [(r["row"], r["status"], r["difficulty"], r["run"]) for r in missing] == [("N", "not run", "easy", 0),
                                                                                    ("M", "not run", "easy", 0)]
    assert missing[1]["reason"] == "make it with `python benchmarks/tables.py mapping --rows m`"
    never_m = runs_mod.not_run_rows(rows, specs, "mvs", runs_on=lambda dataset, spec: spec.key != "m")
    assert [r["row"] for r in never_m] == ["N"]     # a row the table never runs on a dataset gets no placeholder


def test_a_reworded_row_label_still_merges_by_its_key(monkeypatch):
    """A committed row made under an older label is replaced by a re-run of the same key, and
    a kept one takes its spec's current label (no duplicate, no "not run" beside it)."""
    runs_mod = _module(monkeypatch, "table_runs")
    specs = [runs_mod.RowSpec("a", "A, reworded"), runs_mod.RowSpec("b", "B, reworded")]
    old = [{"dataset": "d", "key": "a", "row": "A", "v": 1, "status": "ok"},
           {"dataset": "d", "key": "b", "row": "B", "v": 1, "status": "ok"}]
    merged = runs_mod.merge_runs(old, [{"dataset": "d", "key": "a", "row": "A, reworded", "v": 2, "status": "ok"}])
    assert [(r["key"], r["v"]) for r in merged] == [("a", 2), ("b", 1)]
    assert runs_mod.not_run_rows(merged, specs, "runtime") == []
    assert [r["row"] for r in runs_mod.order_like(merged, specs)] == ["A, reworded", "B, reworded"]


def test_a_broken_weights_file_is_a_failed_row_and_a_missing_one_not_trained(monkeypatch, tmp_path):
    """Only a weights file that does not exist makes a row "unavailable"; a corrupt one (here
    the spa weights pointed at garbage) is "failed", which the quick tables' check rejects."""
    runs_mod = _module(monkeypatch, "table_runs")
    monkeypatch.setenv("SMAPKIT_CACHE", str(tmp_path / "cache"))
    tiny = ["dataset.width=64", "dataset.height=48", "dataset.duration_s=0.5", "tracker=groundtruth",
            "completer=interp", "pipeline.parallel=false", "progress.enabled=false"]
    corrupt = tmp_path / "spa.pt"
    corrupt.write_bytes(b"not a torch file")
    broken = runs_mod.run_row("spa", "tiny", [*tiny, "mvs=spa", f"mvs.weights={corrupt}"], tmp_path / "broken")
    assert broken["status"] == "failed" and "not a readable weights file" in broken["reason"], broken
    assert "SmapkitError" in (tmp_path / "broken" / "error.txt").read_text()
    with pytest.raises(AssertionError):
        assert_ran(broken)
    untrained = runs_mod.run_row("abl", "tiny", [*tiny, "mvs=spa", "mvs.weights=ablations/never_trained.pt"],
                                 tmp_path / "untrained")
    assert untrained["status"] == "unavailable" and "not trained yet" in untrained["reason"], untrained
    assert_ran(untrained)


@pytest.mark.slow
def test_rows_rerun_merges_into_the_committed_report(quick_all, tmp_path):
    """`--rows prior_interp` re-runs one row into a copy of the quick results; the others stay."""
    out = tmp_path / "results"
    shutil.copytree(quick_all / "results", out)
    before = json.loads((out / "tables_mvs_quick.json").read_text())
    done = tables("mvs", "--quick", "--rows", "prior_interp", "--out", str(out), cwd=tmp_path)
    assert done.returncode == 0, done.stdout[-3000:] + done.stderr[-3000:]
    after = json.loads((out / "tables_mvs_quick.json").read_text())
    assert [(r["dataset"], r["row"]) for r in after["runs"]] == [(r["dataset"], r["row"]) for r in before["runs"]]
    for b, a in zip(before["runs"], after["runs"]):
        assert (a["run_dir"] == b["run_dir"]) == (a["key"] != "prior_interp"), a["row"]
    assert after["rows_run"] == "prior_interp" and "planesweep" in (out / "tables_mvs_quick.md").read_text()
    bad = tables("mapping", "--quick", "--rows", "spa_net", "--out", str(out), cwd=tmp_path)
    assert bad.returncode == 2 and "unknown row 'spa_net'" in bad.stderr and "vio_planesweep" in bad.stderr


def test_runtime_table_has_the_stage_timings(quick):
    result, md = _report(quick / "results", "runtime")
    row, two_sources = result["tables"]["runtime"]["rows"]
    assert two_sources["row"] == "default, ground-truth poses, 2 sources" and "mvs.max_sources=2" in two_sources["overrides"]
    assert all("tracker=groundtruth" in r["overrides"] for r in (row, two_sources))   # the label's poses
    assert row["status"] == "ok"
    for key in ("tracking", "mvs", "fusion", "per_frame", "fps", "realtime_factor", "peak_rss_mb"):
        assert row["values"][key] > 0, key
    assert "## Runtime" in md and "real-time factor" in md


def test_ablation_collects_the_two_sweep_jobs(quick):
    result, md = _report(quick / "results", "ablation")
    rows = result["blocks"][0]["runs"]
    assert [r["swept"] for r in rows] == [["mvs.max_sources=2"], ["mvs.max_sources=3"]]
    assert all(r["status"] == "ok" and r["metrics"]["depth"]["abs_rel"] > 0 for r in rows)
    assert "mvs.max_sources=2" in md and "mvs.max_sources=3" in md


def test_ablation_of_a_folder_with_failed_jobs_reports_them(quick, tmp_path):
    """Copies of a real quick run as a sweep, one without metrics.json and one that only has
    its error line in its log: every job is a row, the failed ones with their reason."""
    run = quick / "work" / "runtime" / "default"
    sweep = tmp_path / "multirun"
    for job, planes in ((0, 12), (1, 16)):
        dst = sweep / f"{job}_mvs.num_planes={planes}"
        shutil.copytree(run, dst)
        overrides = yaml.safe_load((dst / ".hydra" / "overrides.yaml").read_text())
        overrides = [o for o in overrides if not o.startswith("mvs.num_planes=")] + [f"mvs.num_planes={planes}"]
        (dst / ".hydra" / "overrides.yaml").write_text(yaml.safe_dump(overrides))
    (sweep / "1_mvs.num_planes=16" / "metrics.json").unlink()
    (sweep / "2_mvs.num_planes=20").mkdir()
    shutil.copytree(sweep / "0_mvs.num_planes=12" / ".hydra", sweep / "2_mvs.num_planes=20" / ".hydra")
    (sweep / "2_mvs.num_planes=20" / "smapkit.log").write_text(
        "[2026-12-15 12:00:00,000][smapkit.cli][ERROR] - weights/ablations/x.pt: no such weights file\n")
    done = tables("ablation", "--sweep", str(sweep), "--out", str(tmp_path / "out"), cwd=tmp_path)
    assert done.returncode == 0, done.stderr
    result = json.loads((tmp_path / "out" / "tables_ablation.json").read_text())
    runs = result["blocks"][0]["runs"]
    assert [r["status"] for r in runs] == ["ok", "failed", "failed"]
    assert runs[1]["reason"] == "no metrics.json in 1_mvs.num_planes=16"
    assert runs[2]["reason"] == "weights/ablations/x.pt: no such weights file"   # the job's own error line
    md = (tmp_path / "out" / "tables_ablation.md").read_text()
    assert "no metrics.json" in md and "no such weights file" in md
    empty = tables("ablation", "--sweep", str(tmp_path / "out"), "--out", str(tmp_path / "out2"), cwd=tmp_path)
    assert empty.returncode == 2 and "no job folders" in empty.stderr



@pytest.mark.skipif(not SHARED_HOLOLENS.is_dir(), reason="../shared/data is absent")
@pytest.mark.slow
def test_the_real_split_trains_on_early_frames_and_scores_later_ones(tmp_path):
    done = subprocess.run([sys.executable, str(ROOT / "benchmarks" / "real_split.py"), "--quick", "--work",
                           str(tmp_path / "work"), "--out", str(tmp_path)], cwd=tmp_path, capture_output=True,
                          text=True, timeout=900)
    assert done.returncode == 0, done.stdout[-3000:] + done.stderr[-3000:]
    result = json.loads((tmp_path / "real_split_quick.json").read_text())
    assert [r["status"] for r in result["rows"]] == ["ok"] * 5
    for r in result["rows"]:
        assert "dataset.start=90" in r["overrides"] and r["metrics"]["frames"] == 12
    tuned = [r for r in result["rows"] if "fine-tuned" in r["row"]]
    assert len(tuned) == 2 and all(any(o.startswith("mvs.weights=") for o in r["overrides"]) for r in tuned)
    assert "frames 90-end" in (tmp_path / "real_split_quick.md").read_text()


@pytest.mark.skipif(not SHARED_HOLOLENS.is_dir(), reason="../shared/data is absent")
@pytest.mark.slow
def test_the_self_taught_real_split_adapts_on_early_frames_with_and_without_pseudo_labels(tmp_path):
    done = subprocess.run([sys.executable, str(ROOT / "benchmarks" / "real_split.py"), "--quick", "--levers", "self",
                           "--work", str(tmp_path / "work"), "--out", str(tmp_path)], cwd=tmp_path,
                          capture_output=True, text=True, timeout=900)
    assert done.returncode == 0, done.stdout[-3000:] + done.stderr[-3000:]
    result = json.loads((tmp_path / "real_split_self_quick.json").read_text())
    runs = result["adaptation_runs"]
    assert [r["status"] for r in runs] == ["ok", "ok"]
    assert all("dataset.start=90" not in r["overrides"] for r in runs)
    assert ["adapt.w_pseudo=1.0" in r["overrides"] for r in runs] == [False, True]
    assert [r["status"] for r in result["rows"]] == ["ok"] * 4     # quick: the self-taught rows only
    taught = [r for r in result["rows"] if "self-taught" in r["row"] and "mvs=spa" in r["overrides"]]
    checked = [r for r in result["rows"] if "self-taught" in r["row"] and "mvs=spa_checked" in r["overrides"]]
    assert len(taught) == len(checked) == 2 and all("dataset.start=90" in r["overrides"] for r in taught + checked)
    assert [f"mvs.weights={Path(r['run_dir']) / 'adapted.pt'}" in t["overrides"] for r, t in zip(runs, taught)] == [True, True]


def test_learning_curve_adds_the_budget_before_the_run(monkeypatch):
    """Each validation's CPU-hours are the summed step seconds up to it (times the threads)
    plus the offset; steps and samples are cumulative too."""
    lc = _module(monkeypatch, "learning_curve")
    history = {"train": [{"step": 10, "seconds": 1800.0}, {"step": 20, "seconds": 1800.0}, {"step": 30, "seconds": 3600.0}],
               "val": [{"step": 20, "abs_diff": 0.2, "abs_rel": 0.1, "delta_1.25": 0.9},
                       {"step": 0, "abs_diff": 0.3, "abs_rel": 0.2, "delta_1.25": 0.8}]}
    rows = lc.curve(history, offset_steps=100, offset_cpu_hours=2.0, threads=2, batch=4)
    assert [(r["run_step"], r["step"], r["samples"], r["cpu_hours"]) for r in rows] == [(0, 100, 400, 2.0),
                                                                                       (20, 120, 480, 4.0)]


def test_learning_budget_extrapolates_the_gain_per_doubling(monkeypatch):
    """A curve losing 0.01 m per doubling of CPU-hours reaches a target 0.03 m below its last
    point three doublings later; a curve that got worse never does; one at the target needs
    what it spent; the step-0 row (no CPU-hours) is left out of the fit."""
    lb = _module(monkeypatch, "learning_budget")
    improving = [{"cpu_hours": 0.0, "abs_diff": 0.5}] + [{"cpu_hours": h, "abs_diff": 0.2 - 0.01 * k}
                                                         for k, h in enumerate([1.0, 2.0, 4.0])]
    fit = lb.extrapolate(improving, target=0.15)
    assert fit["points"] == 3 and fit["gain_per_doubling"] == 0.01 and fit["fit_at_last"] == 0.18
    assert fit["doublings"] == 3.0 and abs(fit["cpu_hours_to_target"] - 32.0) < 1e-6
    worse = [{"cpu_hours": h, "abs_diff": 0.1 + 0.01 * k} for k, h in enumerate([1.0, 2.0, 4.0])]
    assert lb.extrapolate(worse, target=0.05)["cpu_hours_to_target"] is None
    assert lb.extrapolate(worse, target=0.5)["cpu_hours_to_target"] == 4.0
    assert lb.fmt_hours(None).startswith("never") and lb.fmt_hours(None, points=1).startswith("too few")


def test_learning_budget_compares_curves_at_one_budget(monkeypatch):
    """A curve's AbsDiff some CPU-hours after its first validation is interpolated between the
    validations around it; a curve that stops before that budget has none."""
    lb = _module(monkeypatch, "learning_budget")
    rows = [{"cpu_hours": 5.0, "abs_diff": 0.20}, {"cpu_hours": 6.0, "abs_diff": 0.16}, {"cpu_hours": 7.0, "abs_diff": 0.18}]
    assert abs(lb.at_budget(rows, 0.5) - 0.18) < 1e-9 and abs(lb.at_budget(rows, 1.5) - 0.17) < 1e-9
    assert lb.at_budget(rows, 0.0) == 0.20 and lb.at_budget(rows, 2.5) is None


def test_learning_budget_target_is_the_hardest_seed(monkeypatch):
    """The target ratio is plane sweep over the network on the synthetic seed where it is smallest."""
    lb = _module(monkeypatch, "learning_budget")

    def row(name, dataset, abs_diff):
        return {"row": name, "dataset": dataset, "status": "ok", "values": {"abs_diff": abs_diff}}

    table = {"tables": {"mvs_depth": {"rows": [
        row(lb.SWEEP_ROW, "synthetic seed 1", 0.06), row(lb.NETWORK_ROW, "synthetic seed 1", 0.10),
        row(lb.SWEEP_ROW, "synthetic seed 2", 0.07), row(lb.NETWORK_ROW, "synthetic seed 2", 0.14),
        row(lb.SWEEP_ROW, "hololens", 0.2), row(lb.NETWORK_ROW, "hololens", 0.8)]}}}
    ratio, ratios = lb.target_ratio(table)
    assert ratio == 0.5 and set(ratios) == {"synthetic seed 1", "synthetic seed 2"}
    with pytest.raises(SystemExit, match="spa_fine"):
        lb.target_ratio(table, lb.NETWORK_ROWS["spa_fine"])     # a network row the table lacks


def test_a_report_records_its_command_with_the_note_left_out(monkeypatch):
    common = _module(monkeypatch, "bench_common")
    argv = ["benchmarks/x.py", "--rows", "a", "--note", "steps 0 -- 250 --rows b said", "--name", "n"]
    assert common.without_note(argv) == ["benchmarks/x.py", "--rows", "a", "--note", "TEXT", "--name", "n"]
    assert common.without_note(["x.py", "--note=a -- b", "--out", "o"]) == ["x.py", "--note=TEXT", "--out", "o"]
    monkeypatch.setattr(common.sys, "argv", argv)
    command = common.report_meta(note="steps 0 -- 250 --rows b said")["command"]
    assert command.endswith("--rows a --note TEXT --name n") and "said" not in command
