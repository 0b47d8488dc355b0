"""benchmarks/profile_run.py's aggregation of py-spy's raw collapsed stacks (no py-spy run here):
thread names, stages from the outermost pipeline step, parts from the plugin method a step
calls, and the shares."""
from __future__ import annotations

STEP = "StageSteps._dense_depth (smapkit/mapping/steps.py:150);StageSteps._call (smapkit/mapping/steps.py:77)"
LAMBDA = "StageSteps._dense_depth.<locals>.<lambda> (smapkit/mapping/steps.py:152)"
BOOT = "Thread._bootstrap (threading.py:1002);Thread.run (threading.py:982)"
RAW = f"""\
thread (11);<module> (<string>:1);_find_and_load (<frozen importlib._bootstrap>:1176) 5
thread (11): MainThread;main (smapkit/cli.py:80);Pipeline._run_parallel (smapkit/mapping/pipeline.py:290);StageSteps._track (smapkit/mapping/steps.py:110);GroundTruthTracker.track (plugins/trackers/groundtruth.py:40) 10
thread (11): MainThread;Pipeline._run_parallel (smapkit/mapping/pipeline.py:290);Pipeline._frames (smapkit/mapping/pipeline.py:150);SyntheticDataset.__iter__ (smapkit/datasets/synthetic.py:90) 5
thread (22): smapkit-depth;{BOOT};{STEP};{LAMBDA};SpaCompleter.complete (plugins/networks/plugins.py:60);Conv2d._conv_forward (torch/nn/modules/conv.py:549) 20
thread (22): smapkit-depth;{BOOT};{STEP};{LAMBDA};SpaMVS.predict (plugins/networks/plugins.py:90);Conv2d._conv_forward (torch/nn/modules/conv.py:549) 30
thread (22): smapkit-depth;{BOOT};StageSteps._dense_depth (smapkit/mapping/steps.py:160);sparse_depth_map (smapkit/core/geometry.py:10) 5
thread (33): smapkit-fusion;{BOOT};StageSteps._fuse (smapkit/mapping/steps.py:180);StageSteps._call (smapkit/mapping/steps.py:77);StageSteps._fuse.<locals>.<lambda> (smapkit/mapping/steps.py:182);Open3DFuser.integrate (plugins/fusers/open3d_tsdf.py:130) 15
thread (11): MainThread;Pipeline.run (smapkit/mapping/pipeline.py:160);Pipeline._finish (smapkit/mapping/pipeline.py:170);Open3DFuser.extract_mesh (plugins/fusers/open3d_tsdf.py:150) 10
"""


def test_stacks_are_split_into_threads_stages_and_parts(load_script):
    bench = load_script("profile_run")
    rows = bench.parse_raw(RAW)
    assert rows[0][0] == "MainThread" and len(rows) == 8   # the first line takes the name given later
    out = bench.aggregate(rows, rate=50, top=3)
    assert out["samples"] == 100 and out["cpu_s"] == 2.0
    assert out["threads"] == {"smapkit-depth": 55.0, "MainThread": 30.0, "smapkit-fusion": 15.0}
    stages = out["stages"]
    assert {s: v["share"] for s, v in stages.items()} == {"tracking": 10.0, "depth": 55.0, "fusion": 15.0,
                                                          "meshing": 10.0, "main": 10.0}
    assert stages["depth"]["parts"] == {"mvs": 30.0, "completion": 20.0, "sparse depth": 5.0}
    assert stages["fusion"]["parts"] == {"integrate": 15.0}
    assert stages["main"]["parts"] == {"imports": 5.0, "frame reading": 5.0}
    assert stages["depth"]["self"][0] == ["Conv2d._conv_forward (torch/nn/modules/conv.py)", 50.0]
    inclusive = dict(map(tuple, stages["depth"]["inclusive"]))
    assert inclusive["Conv2d._conv_forward (torch/nn/modules/conv.py)"] == 50.0
    assert not any("_call" in f or "<lambda>" in f for f in inclusive)   # the step's scaffolding is left out
