"""The command line, run as a user would, in subprocesses."""
import json
import os
import subprocess
import sys
import time
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
#: a 4 s sequence at 128x96, tracked with ground-truth poses (gtsam_vio, the default, needs about 4 s to start)
TINY = ["tracker=groundtruth", "dataset.width=128", "dataset.height=96", "dataset.duration_s=4",
        "evaluation.mesh_samples=20000"]


def smapkit(*args, env=None, cwd=None):
    return subprocess.run([sys.executable, "-m", "smapkit", *args], capture_output=True, text=True,
                          env=env, cwd=cwd, timeout=600)


def _cache_env(tmp_path_factory):
    env = dict(os.environ)
    env["SMAPKIT_CACHE"] = str(tmp_path_factory.getbasetemp() / "cache")
    return env


def test_unknown_plugin_is_one_line_with_choices():
    out = smapkit("+mvs=nope")
    assert out.returncode == 2
    lines = out.stderr.strip().splitlines()
    assert len(lines) == 1 and "unknown mvs 'nope'" in lines[0] and "planesweep" in lines[0]


def test_malformed_override_is_one_line():
    out = smapkit("mvs=[oops")
    assert out.returncode == 2 and len(out.stderr.strip().splitlines()) == 1
    assert "malformed override" in out.stderr


def test_missing_dataset_path_is_one_line(tmp_path):
    out = smapkit("dataset=euroc", f"dataset.path={tmp_path / 'nowhere'}", f"hydra.run.dir={tmp_path / 'run'}")
    assert out.returncode == 2, out.stderr
    assert "Traceback" not in out.stderr
    assert str(tmp_path / "nowhere") in out.stderr.strip().splitlines()[-1]


def test_a_dataset_without_an_imu_under_the_default_tracker_is_one_line_naming_the_fix(tmp_path):
    import cv2
    import numpy as np

    (tmp_path / "walk" / "images").mkdir(parents=True)   # a folder recording: images and K.txt, no IMU
    rng = np.random.default_rng(0)
    for i in range(3):
        cv2.imwrite(str(tmp_path / "walk" / "images" / f"{i:04d}.png"), rng.integers(0, 255, (48, 64, 3), np.uint8))
    np.savetxt(tmp_path / "walk" / "K.txt", [[50.0, 0, 32], [0, 50.0, 24], [0, 0, 1]])
    out = smapkit("dataset=folder", f"dataset.path={tmp_path / 'walk'}", f"hydra.run.dir={tmp_path / 'run'}")
    assert out.returncode == 2, out.stderr[-3000:]
    lines = out.stderr.strip().splitlines()
    assert len(lines) == 1, lines
    assert "tracker=gtsam_vio (the default tracker) needs an IMU" in lines[0]
    assert all(fix in lines[0] for fix in ("tracker=gtsam_vo", "tracker=groundtruth", "+experiment=oracle"))
    assert not (tmp_path / "run" / "metrics.json").exists()   # stopped before the run (and the networks)


def test_paper_command_runs_and_writes_the_contract_outputs(tmp_path, tmp_path_factory):
    run_dir = tmp_path / "run"
    out = smapkit("+tracker=groundtruth", "+mvs=planesweep", *TINY, f"hydra.run.dir={run_dir}",
                  env=_cache_env(tmp_path_factory))
    assert out.returncode == 0, out.stderr[-3000:]
    for name in ["mesh.ply", "trajectory.txt", "metrics.json", ".hydra/config.yaml"]:
        assert (run_dir / name).is_file(), name
    assert list((run_dir / "keyframes" / "depth").glob("*.png"))
    metrics = json.loads((run_dir / "metrics.json").read_text())
    rows = [r for r in (run_dir / "trajectory.txt").read_text().splitlines() if r and not r.startswith("#")]
    assert metrics["frames"] == len(rows) and all(len(r.split()) == 8 for r in rows)
    assert {"trajectory", "depth", "depth_fused", "mesh", "timing_ms"} <= set(metrics)
    assert metrics["trajectory"]["ate_rmse_m"] < 1e-6  # ground-truth tracking
    assert 0 < metrics["mesh"]["fscore"] <= 1
    for key in ["tracking", "mvs", "fusion", "per_frame", "fps", "realtime_factor"]:
        assert metrics["timing_ms"][key] > 0

    # scoring the run directory again rebuilds the same ground truth and agrees
    again = subprocess.run([sys.executable, "-m", "smapkit.evaluate", str(run_dir), "--out", str(tmp_path / "m.json")],
                           capture_output=True, text=True, env=_cache_env(tmp_path_factory), timeout=600)
    assert again.returncode == 0, again.stderr[-3000:]
    rescored = json.loads((tmp_path / "m.json").read_text())
    assert rescored["mesh"]["fscore"] == pytest.approx(metrics["mesh"]["fscore"], abs=1e-6)
    assert rescored["depth"]["abs_rel"] == pytest.approx(metrics["depth"]["abs_rel"], abs=1e-3)  # mm PNGs


def test_a_vio_runs_trajectory_file_scores_as_its_metrics(tmp_path, tmp_path_factory):
    """The README's evaluate command on a gtsam_vio run's ``trajectory.txt`` gives the ATE of
    its ``metrics.json``: the frames before the start are not in the file (they were identity
    rows, scored 10x worse than the metrics said)."""
    run_dir = tmp_path / "run"
    out = smapkit("+tracker=gtsam_vio", "tracker.init_kf_parallax_deg=1.0", "tracker.init_min_span_s=1.0",
                  "tracker.init_keyframes=10", "tracker.refine_after_s=[]", "completer=interp", "mvs=planesweep", "dataset.width=160",
                  "dataset.height=120", "dataset.duration_s=5", "evaluation.mesh_samples=20000",
                  f"hydra.run.dir={run_dir}", env=_cache_env(tmp_path_factory))
    assert out.returncode == 0, out.stderr[-3000:]
    metrics = json.loads((run_dir / "metrics.json").read_text())
    tr = metrics["trajectory"]
    rows = [r for r in (run_dir / "trajectory.txt").read_text().splitlines() if r and not r.startswith("#")]
    assert tr["frames_not_ok"] > 0, "the VIO started at once: this test needs frames before its start"
    assert len(rows) == metrics["frames"] - tr["frames_not_ok"] == tr["matched"]
    euroc = [r for r in (run_dir / "trajectory_euroc.csv").read_text().splitlines() if r and not r.startswith("#")]
    assert len(euroc) == len(rows)
    scored = subprocess.run([sys.executable, "-m", "smapkit.evaluate", "--trajectory", str(run_dir / "trajectory.txt"),
                             "--gt-trajectory", str(run_dir / "groundtruth.txt"), "--align", "se3",
                             "--out", str(tmp_path / "m.json")], capture_output=True, text=True, timeout=600)
    assert scored.returncode == 0, scored.stderr[-3000:]
    again = json.loads((tmp_path / "m.json").read_text())["trajectory"]
    assert again["ate_rmse_m"] == pytest.approx(tr["ate_rmse_m"], rel=1e-6, abs=1e-6)
    assert again["matched"] == tr["matched"]


@pytest.fixture(scope="module")
def toy_site(tmp_path_factory):
    """The toy plugin package installed (as a user would) into its own folder."""
    target = tmp_path_factory.mktemp("toy_site")
    subprocess.run([sys.executable, "-m", "pip", "install", "-q", "--no-deps", "--no-build-isolation",
                    "--target", str(target), str(ROOT / "tests" / "toy_plugin")], check=True,
                   capture_output=True, timeout=300)
    return target


def test_third_party_plugin_is_listed_and_usable(toy_site, tmp_path, tmp_path_factory):
    env = _cache_env(tmp_path_factory)
    env["PYTHONPATH"] = os.pathsep.join([str(toy_site), env.get("PYTHONPATH", "")])
    listing = smapkit("--plugins", env=env)
    assert listing.returncode == 0 and "toy tracker (tests)" in listing.stdout
    out = smapkit(*TINY, "+tracker=toy", "tracker.every=4", f"hydra.run.dir={tmp_path / 'run'}", env=env)  # toy last
    assert out.returncode == 0, out.stderr[-3000:]
    metrics = json.loads((tmp_path / "run" / "metrics.json").read_text())
    assert metrics["plugins"]["tracker"] == "toy"
    assert metrics["keyframes"] == -(-metrics["frames"] // 4)


@pytest.mark.slow   # a multirun sweep in the default suite: tests/training/test_train.py (ablation presets)
def test_joblib_multirun_sweeps_in_parallel_sharing_one_cached_world(tmp_path):
    env = dict(os.environ, SMAPKIT_CACHE=str(tmp_path / "fresh_cache"))  # both jobs need the world
    out = smapkit("-m", "mvs=planesweep", "mvs.num_planes=24,32", "hydra/launcher=joblib", "hydra.launcher.n_jobs=2", *TINY,
                  f"hydra.sweep.dir={tmp_path / 'sweep'}", env=env)
    assert out.returncode == 0, out.stderr[-3000:]
    runs = sorted((tmp_path / "sweep").glob("*/metrics.json"))
    assert len(runs) == 2
    import yaml

    # each job composed its own value (the config Hydra saved for the job, not the command) ...
    planes = {yaml.safe_load((r.parent / ".hydra" / "config.yaml").read_text())["mvs"]["num_planes"]: r
              for r in runs}
    assert sorted(planes) == [24, 32]
    for n, r in planes.items():
        assert f"mvs.num_planes={n}" in (r.parent / ".hydra" / "overrides.yaml").read_text()
    # ... and ran with it: the same frames and keyframes, other depth
    m24, m32 = (json.loads(planes[n].read_text()) for n in (24, 32))
    assert m24["plugins"]["mvs"] == m32["plugins"]["mvs"] == "planesweep"
    assert m24["mapped_keyframes"] == m32["mapped_keyframes"] > 0
    assert m24["depth"]["abs_rel"] != m32["depth"]["abs_rel"]
    assert len(list((tmp_path / "fresh_cache" / "world").glob("*/smapkit_world.json"))) == 1


def _toy_env(toy_site, tmp_path_factory):
    env = _cache_env(tmp_path_factory)
    env["PYTHONPATH"] = os.pathsep.join([str(toy_site), env.get("PYTHONPATH", "")])
    return env


def _wait_for(condition, proc=None, deadline_s=600):
    """Poll ``condition`` (generous deadline, no timing assumed); fails early if ``proc`` ended."""
    end = time.monotonic() + deadline_s
    while not condition():
        assert time.monotonic() < end, "condition not reached in time"
        assert proc is None or proc.poll() is None, f"the run ended first: {proc.communicate()[1][-3000:]}"
        time.sleep(0.1)


SLOW_TOY = ["tracker=groundtruth", "+mvs=toy_flaky", "mvs.delay_s=0.3", "dataset.width=128", "dataset.height=96",
            "dataset.duration_s=12", "evaluation.mesh_samples=20000"]


# SIGTERM takes the same path as SIGINT; a second request dropping the queue is also
# tests/mapping/test_pipeline.py's test_a_second_stop_request_drops_the_queue
@pytest.mark.parametrize("sig,code,twice", [("SIGINT", 130, False), pytest.param("SIGTERM", 143, False, marks=pytest.mark.slow),
                                             pytest.param("SIGINT", 130, True, marks=pytest.mark.slow)])
def test_a_stop_signal_writes_every_output_and_exits_128_plus_its_number(sig, code, twice, toy_site, tmp_path,
                                                                        tmp_path_factory):
    import signal

    run_dir = tmp_path / "run"
    from smapkit.datasets.synthetic import SyntheticConfig, sequence_config
    from smapkit.world.sequence import ensure_sequence
    ensure_sequence(sequence_config(SyntheticConfig(width=128, height=96, duration_s=12)),
                    tmp_path_factory.getbasetemp() / "cache")  # render first, so the signal hits the mapping
    proc = subprocess.Popen([sys.executable, "-m", "smapkit", *SLOW_TOY, f"hydra.run.dir={run_dir}"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            env=_toy_env(toy_site, tmp_path_factory))
    depth_dir, log_file = run_dir / "keyframes" / "depth", run_dir / "smapkit.log"
    _wait_for(lambda: depth_dir.is_dir() and len(list(depth_dir.glob("*.png"))) >= 2, proc)
    proc.send_signal(getattr(signal, sig))
    if twice:  # the second signal, once the first was seen: drop the queue, still write
        _wait_for(lambda: log_file.is_file() and "no more frames" in log_file.read_text(), proc)
        proc.send_signal(getattr(signal, sig))
    _, err = proc.communicate(timeout=600)
    assert proc.returncode == code, err[-3000:]
    metrics = json.loads((run_dir / "metrics.json").read_text())
    assert metrics["interrupted"] is True and metrics["signal"] == sig and metrics["frames"] < 240
    assert len(list(depth_dir.glob("*.png"))) == metrics["mapped_keyframes"]
    assert (run_dir / "mesh.ply").is_file() and (run_dir / "trajectory.txt").is_file()
    rows = [r for r in (run_dir / "trajectory.txt").read_text().splitlines() if r and not r.startswith("#")]
    assert len(rows) == metrics["frames"]
    assert not list(run_dir.rglob(".*.tmp*")), "a temporary file was left behind"
    if twice:
        assert "stop requested again" in log_file.read_text()


def test_a_failing_keyframe_is_skipped_or_ends_the_run_with_exit_1(toy_site, tmp_path, tmp_path_factory):
    env = _toy_env(toy_site, tmp_path_factory)
    skip = smapkit("+mvs=toy_flaky", "mvs.fail_on=3", *TINY, f"hydra.run.dir={tmp_path / 'skip'}", env=env)
    assert skip.returncode == 0, skip.stderr[-3000:]
    faults = json.loads((tmp_path / "skip" / "metrics.json").read_text())["faults"]
    assert faults["counts"] == {"mvs": 1} and faults["first"][0]["keyframe_id"] == 3

    crash = smapkit("+mvs=toy_flaky", "mvs.fail_on=3", "pipeline.on_stage_error=raise", *TINY,
                    f"hydra.run.dir={tmp_path / 'raise'}", env=env)
    assert crash.returncode == 1, crash.stderr[-3000:]
    last = crash.stderr.strip().splitlines()[-1]
    assert "mvs=toy_flaky failed on keyframe 3" in last and "toy_flaky cannot see keyframe 3" in last
    metrics = json.loads((tmp_path / "raise" / "metrics.json").read_text())
    assert metrics["mapped_keyframes"] >= 1 and "StageError" in metrics["error"]
    assert (tmp_path / "raise" / "mesh.ply").is_file() and (tmp_path / "raise" / "trajectory.txt").is_file()


def test_resume_continues_from_the_last_checkpoint(toy_site, tmp_path, tmp_path_factory):
    env = _toy_env(toy_site, tmp_path_factory)
    first, second = tmp_path / "first", tmp_path / "second"
    out = smapkit("+mvs=toy_flaky", "pipeline.max_frames=40", "pipeline.checkpoint_every=2", *TINY,
                  f"hydra.run.dir={first}", env=env)
    assert out.returncode == 0, out.stderr[-3000:]
    state = json.loads((first / "checkpoint" / "state.json").read_text())
    assert state["map"] is True and len(state["fused_keyframes_ns"]) >= 2
    wrong = smapkit("+mvs=toy_flaky", "seed=5", f"+resume={first}", *TINY, f"hydra.run.dir={tmp_path / 'x'}", env=env)
    assert wrong.returncode == 2 and "differs at seed" in wrong.stderr
    out = smapkit("+mvs=toy_flaky", f"+resume={first}", *TINY, f"hydra.run.dir={second}", env=env)
    assert out.returncode == 0, out.stderr[-3000:]
    metrics = json.loads((second / "metrics.json").read_text())
    assert metrics["restored_keyframes"] == len(state["fused_keyframes_ns"]) and metrics["resume_map_loaded"]
    assert metrics["resume_max_pose_change_m"] < 1e-6 and metrics["frames"] == 80  # TUM text: 1e-9 m
    assert metrics["mapped_keyframes"] > metrics["restored_keyframes"]
    for ts in state["fused_keyframes_ns"]:
        name = f"keyframes/depth/{ts}.png"
        assert (second / name).read_bytes() == (first / name).read_bytes()
    assert len(list((second / "keyframes" / "depth").glob("*.png"))) == metrics["mapped_keyframes"]


@pytest.mark.parametrize("sig", ["SIGINT", "SIGTERM", "SIGHUP"])
def test_stop_signals_become_stop_requests_and_abort_before_mapping(sig):
    import signal

    from smapkit.cli import SetupInterrupted, _stop_signals
    from smapkit.mapping.policy import StopRequest

    number = getattr(signal, sig)
    before = signal.getsignal(number)
    stop = StopRequest()
    with pytest.raises(SetupInterrupted) as info:  # before the pipeline runs: abort at once
        with _stop_signals(stop):
            os.kill(os.getpid(), number)
            time.sleep(5)  # the handler raises as soon as the signal is delivered
    assert info.value.signal_number == number and stop.reason == sig
    stop = StopRequest()
    with _stop_signals(stop):
        stop.phase = "running"      # while mapping: requests, no exception
        os.kill(os.getpid(), number)
        os.kill(os.getpid(), number)
        deadline = time.monotonic() + 60
        while stop.count < 2 and time.monotonic() < deadline:
            time.sleep(0.01)
    assert stop.count == 2 and stop.stop_now and stop.reason == sig
    assert signal.getsignal(number) == before   # handlers restored
