import numpy as np
import pytest

from smapkit.interfaces import MVSNet
from smapkit.pipeline import Pipeline
from smapkit.testing import build, small_sequence


class _Replay:
    """A dataset over the cached small sequence's frames."""

    def __init__(self, limit=None):
        self.frames, self.ds = small_sequence()
        self.limit = limit

    @property
    def rig(self):
        return self.ds.rig

    def __len__(self):
        return len(self.frames)

    def __iter__(self):
        return iter(self.frames[:self.limit])


def _pipeline(parallel, mvs=None, **kw):
    return Pipeline(_Replay(40), build("tracker", "groundtruth"), build("keyframes", "penalty"),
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


class _Exploding(MVSNet):
    def predict(self, window, prior):
        raise RuntimeError("boom in mvs")


@pytest.mark.parametrize("parallel", [False, True])
def test_a_failing_stage_surfaces_its_error(parallel):
    with pytest.raises(RuntimeError, match="boom in mvs"):
        _pipeline(parallel, mvs=_Exploding()).run()


def test_observers_see_frames_depths_and_meshes():
    seen = {"tracked": 0, "depth": 0, "mesh": 0}

    class Counter:
        def on_tracked(self, r): seen["tracked"] += 1
        def on_depth(self, kf, pred): seen["depth"] += 1
        def on_mesh(self, mesh): seen["mesh"] += 1

    res = _pipeline(True, observers=[Counter()], mesh_every=1).run()
    assert seen["tracked"] == res.frames
    assert seen["depth"] == len(res.mapped) == seen["mesh"]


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
