import dataclasses
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from smapkit.core.errors import SmapkitError
from smapkit.core.interfaces import MVSNet
from smapkit.mapping.pipeline import Pipeline
from smapkit.mapping.policy import StageError, StopRequest
from smapkit.testing import SmallSequenceReplay, build, small_sequence
from smapkit.core.types import DepthPrediction, DepthPrior


def _pipeline(parallel, mvs=None, **kw):
    return Pipeline(SmallSequenceReplay(40), build("tracker", "groundtruth"), build("keyframes", "penalty"),
                    build("completer", "interp"), mvs or build("mvs", "planesweep"),
                    build("fuser", "open3d"), parallel=parallel, queue_size=2, **kw)


def test_parallel_and_sequential_give_the_same_map():
    seq = _pipeline(False).run()
    par = _pipeline(True).run()
    assert seq.frames == par.frames == 40
    assert [m.keyframe.timestamp_ns for m in seq.mapped] == [m.keyframe.timestamp_ns for m in par.mapped]
    assert len(seq.mapped) >= 2
    for a, b in zip(seq.mapped, par.mapped):
        np.testing.assert_array_equal(a.prediction.depth, b.prediction.depth)
    assert len(seq.mesh.vertices) == len(par.mesh.vertices) > 0
    for stage in ["tracking", "selection", "completion", "mvs", "fusion"]:
        assert seq.timings_ms[stage] > 0 and par.timings_ms[stage] > 0
    for res in (seq, par):   # frame-to-map latency: one per fused keyframe, within the run
        assert len(res.latency_s) == len(res.mapped)
        assert all(0 <= s < res.wall_s for s in res.latency_s)


def _os_thread_name() -> str | None:
    """The calling thread's name as Linux shows it (None elsewhere)."""
    path = Path(f"/proc/self/task/{threading.get_native_id()}/comm")
    return path.read_text().strip() if path.is_file() else None


class _Shuffling(MVSNet):
    """planesweep, but slow on every other keyframe, so two workers finish out of order;
    records the threads it ran on and the most calls it saw at once."""

    concurrent = True

    def __init__(self):
        self.inner, self.lock = build("mvs", "planesweep"), threading.Lock()
        self.threads, self.os_names, self.running, self.most_at_once = set(), set(), 0, 0

    def predict(self, window, prior):
        with self.lock:
            self.threads.add(threading.current_thread().name)
            self.os_names.add(_os_thread_name())
            self.running += 1
            self.most_at_once = max(self.most_at_once, self.running)
        try:
            if window.reference.keyframe_id % 2 == 0:
                time.sleep(0.3)
            return self.inner.predict(window, prior)
        finally:
            with self.lock:
                self.running -= 1


def test_two_depth_workers_map_side_by_side_and_give_the_sequential_map():
    seq = _pipeline(False).run()
    mvs = _Shuffling()
    pool = _pipeline(True, mvs=mvs, depth_workers=2).run()
    assert mvs.threads == {"smapkit-depth-0", "smapkit-depth-1"} and mvs.most_at_once == 2
    if sys.platform.startswith("linux"):   # top -H, ps -L and benchmarks/cpu_timeline.py see the same names
        assert mvs.os_names == mvs.threads
    assert [m.keyframe.timestamp_ns for m in seq.mapped] == [m.keyframe.timestamp_ns for m in pool.mapped]
    for a, b in zip(seq.mapped, pool.mapped):
        np.testing.assert_array_equal(a.prediction.depth, b.prediction.depth)
    np.testing.assert_array_equal(seq.mesh.vertices, pool.mesh.vertices)   # fused in the same order
    assert len(pool.latency_s) == len(pool.mapped)


def test_depth_workers_need_plugins_that_declare_concurrent_calls(caplog):
    mvs = _Shuffling()
    mvs.concurrent = False
    with caplog.at_level("WARNING"):
        pipeline = _pipeline(True, mvs=mvs, depth_workers=2)
    assert pipeline.depth_workers == 1 and "do(es) not declare concurrent" in caplog.text
    pipeline.run()
    assert mvs.threads == {"smapkit-depth"}
    if sys.platform.startswith("linux"):
        assert mvs.os_names == {"smapkit-depth"}


class _Exploding(MVSNet):
    concurrent = True

    def predict(self, window, prior):
        raise RuntimeError("boom in mvs")


@pytest.mark.parametrize("parallel, workers", [(False, 1), (True, 1), (True, 2)])
def test_a_failing_stage_surfaces_its_error_under_the_raise_policy(parallel, workers):
    with pytest.raises(StageError, match="mvs=_Exploding failed on keyframe .*boom in mvs"):
        _pipeline(parallel, mvs=_Exploding(), on_stage_error="raise", depth_workers=workers).run()


@pytest.mark.parametrize("background", [False, True])
def test_observers_see_frames_depths_and_meshes(background):
    seen = {"tracked": 0, "depth": 0, "mesh": 0}

    class Counter:
        def on_tracked(self, r): seen["tracked"] += 1
        def on_depth(self, kf, pred): seen["depth"] += 1
        def on_mesh(self, mesh): seen["mesh"] += 1

    res = _pipeline(True, observers=[Counter()], mesh_every=1, mesh_in_background=background).run()
    assert seen["tracked"] == res.frames
    assert seen["depth"] == len(res.mapped)
    if background:   # requests made while the mesher meshes count as one
        assert 1 <= seen["mesh"] <= len(res.mapped)
    else:            # the fusion thread extracts after every fusion, as before
        assert seen["mesh"] == len(res.mapped)


class _CtrlCAt:
    """Raises KeyboardInterrupt in the tracking thread after ``n`` frames, like a Ctrl-C."""

    def __init__(self, n):
        self.n, self.seen = n, 0

    def on_tracked(self, result):
        self.seen += 1
        if self.seen == self.n:
            raise KeyboardInterrupt

    def on_depth(self, kf, pred):
        pass

    def on_mesh(self, mesh):
        pass


def test_ctrl_c_maps_the_queued_keyframes_and_keeps_everything():
    res = _pipeline(True, observers=[_CtrlCAt(30)]).run()
    assert res.interrupted and res.frames == 30
    # the keyframe of frame 30 was made but not queued; all before it are mapped
    ref = _pipeline(False, max_frames=29).run()
    assert [m.keyframe.timestamp_ns for m in res.mapped] == [m.keyframe.timestamp_ns for m in ref.mapped]
    assert len(res.mapped) >= 2 and len(res.mesh.vertices) > 0


# ------------------------------------------------------------------ reliability: faults, backlog, stops

def _true_depth(keyframe) -> np.ndarray:
    """The small sequence's ground-truth depth of ``keyframe``'s frame, looked up by the test
    (the pipeline hands stages keyframes without ground truth)."""
    frames, _ = small_sequence()
    return frames[keyframe.frame_index].gt_depth


class _GroundTruthMVS(MVSNet):
    """Returns the reference's ground-truth depth: fast, so the tests below exercise the
    pipeline's plumbing rather than stereo."""

    def predict(self, window, prior):
        return DepthPrediction(_true_depth(window.reference).astype(np.float32))


class _FailOn:
    """Wraps a stage; on the listed keyframe ids (or frame indices, for a tracker) it raises
    or returns a bad value instead."""

    def __init__(self, inner, ids, how="raise"):
        self.inner, self.ids, self.how = inner, set(ids), how

    def __getattr__(self, name):
        return getattr(self.inner, name)

    def predict(self, window, prior):
        if window.reference.keyframe_id in self.ids or "all" in self.ids:
            if self.how == "raise":
                raise RuntimeError(f"boom on keyframe {window.reference.keyframe_id}")
            return DepthPrediction(np.full_like(_true_depth(window.reference), np.nan))
        return self.inner.predict(window, prior)

    def complete(self, image, sparse, camera):
        prior = self.inner.complete(image, sparse, camera)
        if self.how == "nan" and self._calls() in self.ids:
            return DepthPrior(np.full_like(prior.depth, np.inf))
        return prior

    def _calls(self):
        self.n = getattr(self, "n", -1) + 1
        return self.n

    def track(self, frame):
        res = self.inner.track(frame)
        if frame.index in self.ids:
            if self.how == "raise":
                raise RuntimeError(f"lost on frame {frame.index}")
            return dataclasses.replace(res, world_T_cam=np.full((4, 4), 2.0), keyframe=None)
        return res


class _GatedFuser:
    """An Open3D fuser whose ``integrate`` waits until ``gate`` opens: mapping falls behind."""

    def __init__(self):
        self.inner, self.gate = build("fuser", "open3d"), threading.Event()

    def __getattr__(self, name):
        return getattr(self.inner, name)

    def integrate(self, *args, **kwargs):
        assert self.gate.wait(120), "the gate never opened"
        return self.inner.integrate(*args, **kwargs)


class _SlowFuser(_GatedFuser):
    """An Open3D fuser that takes 0.3 s per keyframe: fusion lags the depth stage."""

    def integrate(self, *args, **kwargs):
        time.sleep(0.3)
        return self.inner.integrate(*args, **kwargs)


def _fast(parallel=True, n=60, **stages_and_options):
    stages = {"tracker": build("tracker", "groundtruth"), "keyframes": build("keyframes", "penalty"),
              "completer": build("completer", "interp"), "mvs": _GroundTruthMVS(),
              "fuser": build("fuser", "open3d")}
    stages.update({k: stages_and_options.pop(k) for k in list(stages_and_options) if k in stages})
    return Pipeline(SmallSequenceReplay(n), stages["tracker"], stages["keyframes"], stages["completer"], stages["mvs"],
                    stages["fuser"], parallel=parallel, queue_size=2, **stages_and_options)


@pytest.fixture(autouse=True)
def no_thread_outlives_a_test():
    before = set(threading.enumerate())
    yield
    left = [t.name for t in set(threading.enumerate()) - before if t.is_alive()]
    assert not left, f"threads outlived the run: {left}"


@pytest.fixture(scope="module")
def reference():
    """The fast pipeline's full run, sequential."""
    return _fast(False).run()


@pytest.mark.parametrize("parallel", [False, True])
def test_a_failing_keyframe_is_skipped_counted_and_named(parallel, reference):
    ids = [m.keyframe.keyframe_id for m in reference.mapped]
    bad = ids[1]
    res = _fast(parallel, mvs=_FailOn(_GroundTruthMVS(), [bad])).run()
    assert [m.keyframe.keyframe_id for m in res.mapped] == [i for i in ids if i != bad]
    assert res.faults["counts"] == {"mvs": 1} and res.faults["policy"] == "skip"
    fault = res.faults["first"][0]
    assert fault["keyframe_id"] == bad and fault["plugin"] == "_FailOn" and "boom" in fault["what"]
    assert len(res.mesh.vertices) > 0


def test_nan_depth_and_inf_prior_are_faults(reference):
    ids = [m.keyframe.keyframe_id for m in reference.mapped]
    res = _fast(mvs=_FailOn(_GroundTruthMVS(), [ids[0]], how="nan"),
                completer=_FailOn(build("completer", "interp"), [2], how="nan")).run()
    assert res.faults["counts"] == {"mvs": 1, "completer": 1}
    assert "NaN/inf" in " ".join(f["what"] for f in res.faults["first"])
    assert len(res.mapped) == len(reference.mapped) - 2
    assert all(np.isfinite(m.prediction.depth).all() for m in res.mapped)


@pytest.mark.parametrize("parallel", [False, True])
def test_raise_policy_stops_naming_plugin_and_keyframe_and_keeps_what_was_made(parallel, reference):
    ids = [m.keyframe.keyframe_id for m in reference.mapped]
    # a slow fuser leaves keyframes ids[:2] predicted but not yet fused when ids[2] fails
    pipe = _fast(parallel, mvs=_FailOn(_GroundTruthMVS(), [ids[2]]), fuser=_SlowFuser(),
                 on_stage_error="raise", names={"mvs": "mynet"})
    with pytest.raises(StageError, match=rf"mvs=mynet failed on keyframe {ids[2]}.*boom") as info:
        pipe.run()
    assert isinstance(info.value.__cause__, RuntimeError)
    assert [m.keyframe.keyframe_id for m in pipe.result.mapped] == ids[:2]
    assert pipe.result.error is info.value and len(pipe.result.mesh.vertices) > 0


def test_consecutive_failures_stop_the_run():
    pipe = _fast(mvs=_FailOn(_GroundTruthMVS(), ["all"]), max_consecutive_failures=3)
    with pytest.raises(StageError, match="failed 3 times in a row"):
        pipe.run()
    assert pipe.result.faults["counts"] == {"mvs": 3} and pipe.result.mapped == []


@pytest.mark.parametrize("how", ["raise", "nonrigid"])
def test_a_tracker_failure_marks_the_frame_and_goes_on(how):
    res = _fast(tracker=_FailOn(build("tracker", "groundtruth"), [5, 6], how=how)).run()
    assert res.frames == 58 and res.frames_read == 60 and res.faults["failed_frames"] == 2
    frames, _ = small_sequence()
    assert frames[5].timestamp_ns not in res.timestamps_ns
    assert all(np.isfinite(T).all() for T in res.world_T_cam)


def test_backlog_wait_loses_nothing_and_drop_oldest_counts_drops(reference):
    fuser = _GatedFuser()

    class OpenAtTheEnd:
        def on_tracked(self, r):
            if r.frame_index == 59:
                fuser.gate.set()
        on_depth = on_mesh = lambda *a: None

    dropping = _fast(fuser=fuser, backlog="drop_oldest", observers=[OpenAtTheEnd()]).run()
    assert dropping.backlog["policy"] == "drop_oldest" and dropping.backlog["dropped_keyframes"] > 0
    assert len(dropping.mapped) < len(reference.mapped)
    assert len(dropping.latency_s) == len(dropping.mapped)   # dropped keyframes have no latency
    fuser = _GatedFuser()
    waiting = _fast(fuser=fuser)
    opener = _open_when(lambda: waiting._backlog["waits"] > 0, fuser.gate)
    res = waiting.run()
    opener.join()
    assert res.backlog["waits"] > 0 and res.backlog["dropped_keyframes"] == 0
    assert [m.keyframe.timestamp_ns for m in res.mapped] == [m.keyframe.timestamp_ns for m in reference.mapped]


def _open_when(condition, gate, deadline_s=120.0):
    """Open ``gate`` once ``condition()`` holds (polled; generous deadline, no timing assumed)."""
    def poll():
        end = time.monotonic() + deadline_s
        while not condition() and time.monotonic() < end:
            time.sleep(0.05)
        gate.set()
    thread = threading.Thread(target=poll)
    thread.start()
    return thread


class _RequestStopAt:
    """Calls ``stop.request`` (what the CLI's signal handler does) at given frames."""

    def __init__(self, stop, frames, then=None):
        self.stop, self.frames, self.then = stop, list(frames), then

    def on_tracked(self, result):
        for f in self.frames:
            if result.frame_index == f:
                self.stop.request("SIGTERM")
        if self.then is not None and result.frame_index == self.frames[-1]:
            self.then()

    def on_depth(self, kf, pred):
        pass

    def on_mesh(self, mesh):
        pass


def test_a_stop_request_maps_the_queue_and_names_the_signal(reference):
    stop = StopRequest()
    res = _fast(stop=stop, observers=[_RequestStopAt(stop, [30])]).run()
    assert res.interrupted and res.stop_reason == "SIGTERM" and res.frames == 31
    mapped = [m.keyframe.timestamp_ns for m in res.mapped]
    assert mapped and mapped == [t for t in [m.keyframe.timestamp_ns for m in reference.mapped]
                                 if t <= res.timestamps_ns[-1]]


def test_a_second_stop_request_drops_the_queue():
    stop, fuser = StopRequest(), _GatedFuser()
    res = _fast(stop=stop, fuser=fuser, backlog="drop_oldest",
                observers=[_RequestStopAt(stop, [40, 40], then=fuser.gate.set)]).run()
    assert res.interrupted and res.frames == 41
    assert res.backlog["dropped_on_stop"] > 0
    assert len(res.mapped) + res.backlog["dropped_on_stop"] <= res.keyframes_total


def test_the_grace_time_bounds_the_mapping_after_a_stop():
    stop, fuser = StopRequest(), _GatedFuser()
    res = _fast(stop=stop, fuser=fuser, grace_s=0.0, backlog="drop_oldest",
                observers=[_RequestStopAt(stop, [40], then=fuser.gate.set)]).run()
    assert res.interrupted and res.backlog["dropped_on_stop"] > 0
    _join_stage_threads()   # a stage busy at the stop finishes its item after run() returns


def _join_stage_threads() -> None:
    """Wait for stage threads that a stop left finishing their current item; they must end."""
    for t in threading.enumerate():
        if t.name.startswith("smapkit-"):
            t.join(60)
    assert not [t for t in threading.enumerate() if t.name.startswith("smapkit-")]  # they end by themselves


class _UserError:
    def complete(self, image, sparse, camera):
        from smapkit.core.errors import SmapkitError
        raise SmapkitError("completer=x: weights file missing")


def test_a_user_error_in_a_stage_is_not_skipped():
    from smapkit.core.errors import SmapkitError

    pipe = _fast(completer=_UserError())
    with pytest.raises(SmapkitError, match="weights file missing"):
        pipe.run()
    assert pipe.result.faults["total"] == 0


class _StuckMVS(MVSNet):
    """Ground-truth depth, but its third call asks to stop (as a SIGTERM would) and hangs
    until ``gate`` opens."""

    def __init__(self, stop):
        self.stop, self.gate, self.calls = stop, threading.Event(), 0

    def predict(self, window, prior):
        self.calls += 1
        if self.calls >= 3:
            self.stop.request("SIGTERM")
            assert self.gate.wait(300)
        return DepthPrediction(_true_depth(window.reference).astype(np.float32))


def test_after_the_grace_time_a_keyframe_stuck_in_mvs_is_not_waited_for():
    stop = StopRequest()
    mvs = _StuckMVS(stop)
    try:
        res = _fast(stop=stop, mvs=mvs, grace_s=0.0, backlog="drop_oldest").run()
        assert res.interrupted and res.backlog["abandoned_in_progress"] == 1
        assert len(res.mapped) == 2 and len(res.mesh.vertices) > 0   # what was fused is kept
        assert any(t.name == "smapkit-depth" for t in threading.enumerate())  # still in predict
    finally:
        mvs.gate.set()
    _join_stage_threads()


# ------------------------------------------------------------------ bounded memory: images held

class _SourceMVS(MVSNet):
    """Ground-truth depth nudged by the mean of the source images: the result depends on
    every source image, so a missing one would show (it raises, a counted fault)."""

    def predict(self, window, prior):
        bright = float(np.mean([s.image.mean() for s in window.sources]))
        return DepthPrediction((_true_depth(window.reference) * (1.0 + 1e-4 * bright)).astype(np.float32))


class _CountingSelector:
    """The penalty selector with a small pool; records the images the map holds at each call."""

    def __init__(self, pool, declare=True):
        from smapkit_plugins.selectors.penalty import PenaltySelector, PenaltySelectorConfig

        self.inner = PenaltySelector(PenaltySelectorConfig(candidate_pool=pool, num_sources=3))
        self.history = self.inner.history if declare else None
        self.held: list[int] = []

    def select(self, keyframe_map, reference_id):
        self.held.append(keyframe_map.images_held())
        return self.inner.select(keyframe_map, reference_id)


@pytest.mark.parametrize("parallel", [False, True])
def test_images_held_stay_bounded_and_results_do_not_change(parallel):
    keep_all, bounded = _CountingSelector(4, declare=False), _CountingSelector(4)
    full = _fast(False, keyframes=keep_all, mvs=_SourceMVS()).run()
    pipe = _fast(parallel, keyframes=bounded, mvs=_SourceMVS())
    res = pipe.run()
    total = res.keyframes_total
    assert total > 2 * bounded.history and res.faults["total"] == full.faults["total"] == 0
    assert keep_all.held[-1] == len(keep_all.held)          # without a history every image stays
    # sequential: the reference and its history; parallel: plus what tracking queued meanwhile
    bound = bounded.history + 1 + (0 if not parallel else pipe.queue_size + 2)
    assert max(bounded.held) <= bound < total and pipe.keyframe_map.images_held() <= bound
    assert all(m.keyframe.image is None and m.prediction.confidence is None for m in res.mapped)
    assert [m.keyframe.timestamp_ns for m in res.mapped] == [m.keyframe.timestamp_ns for m in full.mapped]
    for a, b in zip(res.mapped, full.mapped):
        np.testing.assert_array_equal(a.prediction.depth, b.prediction.depth)
        np.testing.assert_array_equal(a.gt_depth, b.gt_depth)   # the scorer's copy, kept for scoring
    np.testing.assert_array_equal(res.mesh.vertices, full.mesh.vertices)


def test_a_selector_reaching_beyond_its_history_is_a_named_fault():
    sel = _CountingSelector(4)
    sel.history = 1   # claims less than the pool it uses
    res = _fast(False, keyframes=sel, mvs=_SourceMVS(), max_consecutive_failures=0).run()
    assert res.faults["counts"].get("keyframes", 0) > 0 and res.frames == 60
    assert "beyond its history=1" in res.faults["first"][0]["what"]


# ------------------------------------------------------------------ ground truth never reaches a stage

class _Peeking:
    """Wraps a stage and records the ``gt_*`` of everything it is handed."""

    def __init__(self, inner):
        self.inner, self.seen = inner, []

    def __getattr__(self, name):
        return getattr(self.inner, name)

    def _keyframes(self, keyframe_map):
        return [keyframe_map.get(i) for i in keyframe_map.ids()]

    def track(self, frame):
        self.seen.append((frame.gt_depth, frame.gt_world_T_cam))
        return self.inner.track(frame)

    def select(self, keyframe_map, reference_id):
        self.seen += [(k.gt_depth, k.gt_world_T_cam) for k in self._keyframes(keyframe_map)]
        return self.inner.select(keyframe_map, reference_id)

    def predict(self, window, prior):
        self.seen += [(k.gt_depth, k.gt_world_T_cam) for k in (window.reference, *window.sources)]
        return self.inner.predict(window, prior)


class _PlainTracker:
    """tracker=groundtruth's keyframes from the test's own copy of the poses and depth, as a
    tracker that does not declare ``reads_ground_truth``: it is handed frames without them."""

    def __init__(self):
        self.inner = build("tracker", "groundtruth")
        self.seen = []

    def start(self, rig, keyframe_map):
        self.inner.start(rig, keyframe_map)

    def finish(self):
        self.inner.finish()

    def track(self, frame):
        self.seen.append((frame.gt_depth, frame.gt_world_T_cam))
        frames, _ = small_sequence()
        return self.inner.track(frames[frame.index])


@pytest.mark.parametrize("parallel", [False, True])
def test_an_mvs_reading_ground_truth_in_a_pipeline_run_gets_none(parallel):
    tracker = _Peeking(build("tracker", "groundtruth"))        # declares reads_ground_truth
    selector, mvs = _Peeking(build("keyframes", "penalty")), _Peeking(_GroundTruthMVS())
    seen_by_observers = []

    class Watch:
        def on_tracked(self, r):
            if r.keyframe is not None:
                seen_by_observers.append((r.keyframe.gt_depth, r.keyframe.gt_world_T_cam))
        def on_depth(self, kf, pred): seen_by_observers.append((kf.gt_depth, kf.gt_world_T_cam))
        def on_mesh(self, mesh): pass

    pipe = _fast(parallel, tracker=tracker, keyframes=selector, mvs=mvs, observers=[Watch()])
    res = pipe.run()
    assert len(res.mapped) >= 5 and mvs.seen and selector.seen and seen_by_observers
    assert all(d is None and T is None for d, T in mvs.seen + selector.seen + seen_by_observers)
    assert all(d is not None and T is not None for d, T in tracker.seen)    # the oracle gets it
    assert all(pipe.keyframe_map.get(i).gt_depth is None for i in pipe.keyframe_map.ids())
    frames, _ = small_sequence()
    for m in res.mapped:    # the scorer's copy is the dataset's, beside the stripped keyframe
        f = frames[m.keyframe.frame_index]
        assert m.keyframe.gt_depth is None and m.keyframe.gt_world_T_cam is None
        assert m.gt_depth is f.gt_depth and np.array_equal(m.gt_world_T_cam, f.gt_world_T_cam)


def test_a_tracker_that_does_not_declare_reads_ground_truth_gets_frames_without_it(reference):
    tracker = _PlainTracker()
    res = _fast(False, tracker=tracker).run()
    assert len(tracker.seen) == 60 and all(d is None and T is None for d, T in tracker.seen)
    assert [m.keyframe.timestamp_ns for m in res.mapped] == [m.keyframe.timestamp_ns for m in reference.mapped]
    for a, b in zip(res.mapped, reference.mapped):     # scored as before: the pipeline kept the truth
        assert a.gt_depth is b.gt_depth and np.array_equal(a.gt_world_T_cam, b.gt_world_T_cam)


class _LateStart(_PlainTracker):
    """tracker=groundtruth's results, but the first ``late`` frames are reported not ok and
    given only at frame ``late`` as ``recovered`` (a start posed once it initialises)."""

    recovers_frames = 30

    def __init__(self, late=20):
        super().__init__()
        self.late, self.held, self.map = late, [], None

    def start(self, rig, keyframe_map):
        from smapkit.core.interfaces import KeyframeMap
        self.map = keyframe_map
        self.inner.start(rig, KeyframeMap(keep_ground_truth=False))   # its keyframes reach the map late

    def track(self, frame):
        res = super().track(frame)
        for kf in res.keyframes():
            if frame.index >= self.late:
                self.map.add(kf)
        if frame.index < self.late:
            self.held.append(res)
            return dataclasses.replace(res, world_T_cam=np.eye(4), ok=False, keyframe=None)
        if frame.index == self.late:
            for kf in (r.keyframe for r in self.held if r.keyframe is not None):
                self.map.add(kf)
            res = dataclasses.replace(res, recovered=tuple(self.held))
        return res


@pytest.mark.parametrize("parallel", [False, True])
def test_recovered_frames_replace_their_rows_and_their_keyframes_are_mapped(parallel, reference):
    res = _fast(parallel, tracker=_LateStart(20)).run()
    assert res.recovered_frames == 20 and res.recovered_ignored == 0
    # late keyframes' latency counts from their frame, apart from the keyframes posed with theirs
    late = [m for m in res.mapped if m.keyframe.frame_index < 20]
    assert late and len(res.latency_late_s) == len(late) and len(res.latency_s) == len(res.mapped) - len(late)
    assert min(res.latency_late_s) >= 0 and max(res.latency_late_s) < res.wall_s
    assert all(res.tracking_ok) and res.frames == 60
    np.testing.assert_array_equal(np.stack(res.world_T_cam), np.stack(reference.world_T_cam))
    assert res.keyframes_total == reference.keyframes_total
    assert [m.keyframe.timestamp_ns for m in res.mapped] == [m.keyframe.timestamp_ns for m in reference.mapped]
    for a, b in zip(res.mapped, reference.mapped):   # the scorer kept the truth of the late keyframes
        assert a.gt_depth is b.gt_depth and np.array_equal(a.gt_world_T_cam, b.gt_world_T_cam)
        np.testing.assert_allclose(a.prediction.depth, b.prediction.depth, atol=1e-4)


def test_a_recovered_frame_beyond_the_declared_reach_is_counted_not_applied():
    tracker = _LateStart(20)
    tracker.recovers_frames = 5      # it reaches 20 back: the pipeline no longer knows those rows
    res = _fast(False, tracker=tracker).run()
    assert res.recovered_frames + res.recovered_ignored == 20 and res.recovered_ignored > 0
    assert sum(res.tracking_ok) == 60 - res.recovered_ignored


class _HoldsBack(_PlainTracker):
    """tracker=groundtruth's poses, but its keyframes from frame ``hold`` on reach the map only
    in ``flush()`` after the last frame (a refinement that never came)."""

    recovers_frames = 60

    def __init__(self, hold=30):
        super().__init__()
        self.hold, self.held, self.map = hold, [], None

    def start(self, rig, keyframe_map):
        from smapkit.core.interfaces import KeyframeMap
        self.map = keyframe_map
        self.inner.start(rig, KeyframeMap(keep_ground_truth=False))

    def track(self, frame):
        res = super().track(frame)
        if frame.index >= self.hold and res.keyframe is not None:
            self.held.append(res)
            return dataclasses.replace(res, keyframe=None)
        for kf in res.keyframes():
            self.map.add(kf)
        return res

    def flush(self):
        for r in self.held:
            self.map.add(r.keyframe)
        held, self.held = tuple(self.held), []
        return held


@pytest.mark.parametrize("parallel", [False, True])
def test_keyframes_a_tracker_flushes_after_the_last_frame_are_mapped(parallel, reference):
    tracker = _HoldsBack(30)
    res = _fast(parallel, tracker=tracker).run()
    assert tracker.held == [] and res.keyframes_total == reference.keyframes_total
    assert [m.keyframe.timestamp_ns for m in res.mapped] == [m.keyframe.timestamp_ns for m in reference.mapped]
    late = [m for m in res.mapped if m.keyframe.frame_index >= 30]
    assert late and all(m.gt_depth is not None for m in late)   # the scorer kept their truth
    assert res.recovered_frames == len(late) and all(res.tracking_ok)


class _MovingSelector:
    """penalty's windows, but each reference's pose in the map moves 1 cm after its window is
    taken (a tracker refining it while its depth is predicted)."""

    history = None

    def __init__(self):
        self.inner, self.moved = build("keyframes", "penalty"), {}

    def select(self, keyframe_map, reference_id):
        window = self.inner.select(keyframe_map, reference_id)
        if window is not None:
            pose = np.array(window.reference.world_T_cam)
            pose[0, 3] += 0.01
            keyframe_map.update_pose(reference_id, pose)
            self.moved[reference_id] = pose
        return window


def test_a_mapped_keyframe_keeps_the_pose_it_was_fused_at():
    selector = _MovingSelector()
    res = _fast(False, n=30, keyframes=selector).run()
    assert res.mapped and len(selector.moved) == len(res.mapped)
    for m in res.mapped:
        np.testing.assert_array_equal(m.keyframe.world_T_cam, selector.moved[m.keyframe.keyframe_id])


class _SlowTracker:
    """groundtruth, ``seconds`` slower on each of the listed frames."""

    def __init__(self, frames, seconds):
        self.inner, self.frames, self.seconds = build("tracker", "groundtruth"), set(frames), seconds

    def __getattr__(self, name):
        return getattr(self.inner, name)

    def track(self, frame):
        if frame.index in self.frames:
            time.sleep(self.seconds)
        return self.inner.track(frame)


@pytest.mark.parametrize("parallel", [False, True])
def test_playback_hands_frames_over_at_the_camera_rate_and_counts_the_lag(parallel, reference):
    rate = 8.0
    res = _fast(parallel, playback_rate=rate).run()
    assert res.wall_s >= res.sensor_duration_s / rate          # never ahead of the simulated camera
    assert [m.keyframe.timestamp_ns for m in res.mapped] == [m.keyframe.timestamp_ns for m in reference.mapped]
    assert res.playback["rate"] == rate and res.playback["frames"] == res.frames == 60
    slow = _fast(parallel, playback_rate=rate, tracker=_SlowTracker([10], 0.5)).run()
    assert slow.frames == 60 and slow.playback["max_lag_s"] >= 0.4   # late frames are not skipped
    assert slow.playback["frames_late"] >= 1 and slow.playback["max_lag_s"] >= slow.playback["mean_lag_s"]
    assert _fast(parallel).run().playback == {}                        # off by default
    with pytest.raises(SmapkitError, match="pipeline.playback_rate must be 0"):
        _fast(parallel, playback_rate=-1.0)


class _CountedDepth:
    """The small sequence's dataset, counting the depth maps read on demand."""

    def __init__(self):
        self.ds, self.reads = small_sequence()[1], []
        self.rig = self.ds.rig

    def __len__(self):
        return len(self.ds)

    def __iter__(self):
        return iter(self.ds)

    def iter_frames(self, gt_depth=True):
        return self.ds.iter_frames(gt_depth)

    def gt_depth_at(self, timestamp_ns):
        self.reads.append(timestamp_ns)
        return self.ds.gt_depth_at(timestamp_ns)


@pytest.mark.parametrize("parallel", [False, True])
def test_a_run_reads_the_depth_maps_of_its_keyframes_only(parallel):
    from .conftest import TruthOfItsOwn

    def run(dataset):
        return Pipeline(dataset, TruthOfItsOwn(), build("keyframes", "penalty"), build("completer", "interp"),
                        build("mvs", "planesweep"), build("fuser", "open3d"), parallel=parallel, queue_size=2,
                        max_frames=40).run()

    counted = _CountedDepth()
    lazy, eager = run(counted), run(SmallSequenceReplay(40))     # eager: a plain iterable dataset
    assert lazy.frames == eager.frames == 40
    assert len(counted.reads) == lazy.keyframes_total < 40            # one map per keyframe
    assert {m.keyframe.timestamp_ns for m in lazy.mapped} <= set(counted.reads)
    assert len(lazy.mapped) == len(eager.mapped) >= 2
    for a, b in zip(lazy.mapped, eager.mapped):
        assert a.keyframe.timestamp_ns == b.keyframe.timestamp_ns
        np.testing.assert_array_equal(a.gt_depth, b.gt_depth)
        np.testing.assert_array_equal(a.prediction.depth, b.prediction.depth)
