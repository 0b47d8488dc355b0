"""The observers' meshes off the fusion thread (smapkit.mapping.mesher): integration is never
held back by a slow extraction, and the run's final mesh is the full extraction whatever was
meshed for observers. Counts and order only; speed is in benchmarks/threads.py --name meshing."""
import threading

import numpy as np
import pytest

from smapkit.core.interfaces import Fuser, MVSNet
from smapkit.core.types import DepthPrediction
from smapkit.mapping.pipeline import Pipeline
from smapkit.testing import SmallSequenceReplay, build, small_sequence


class _TruthMVS(MVSNet):
    def predict(self, window, prior):
        return DepthPrediction(small_sequence()[0][window.reference.frame_index].gt_depth.astype(np.float32))


class _Meshes:
    def __init__(self):
        self.count, self.threads = 0, set()

    def on_tracked(self, r): pass
    def on_depth(self, kf, pred): pass

    def on_mesh(self, mesh):
        assert len(mesh.triangles) > 0
        self.count += 1
        self.threads.add(threading.current_thread().name)


def _run(fuser, parallel=True, observers=(), **kw):
    return Pipeline(SmallSequenceReplay(40), build("tracker", "groundtruth"), build("keyframes", "penalty"),
                    build("completer", "interp"), _TruthMVS(), fuser, parallel=parallel, queue_size=2,
                    observers=list(observers), **kw).run()


def _same_mesh(a, b):
    """Equal canonical meshes. The triangles are compared by their corners' positions: Open3D's
    multithreaded marching cubes emits vertices in a run-dependent order, and where two vertices
    coincide exactly (position and colour) canonical_mesh cannot order them alike."""
    np.testing.assert_array_equal(a.vertices, b.vertices)
    np.testing.assert_array_equal(a.vertex_colors, b.vertex_colors)

    def corners(m):   # each triangle's corners from its lowest corner on, orientation kept
        c = [tuple(map(tuple, t)) for t in np.asarray(m.vertices)[m.triangles]]
        return sorted(min(t, t[1:] + t[:1], t[2:] + t[:2]) for t in c)

    assert corners(a) == corners(b)


def _stalling(base):
    """``base`` (a fuser class) whose first live_mesh waits, before meshing, until the pipeline
    has integrated two more keyframes: it returns only if fusion goes on while it meshes."""

    class Stalling(base):
        def __init__(self):
            super().__init__()
            self.cond = threading.Condition()
            self.calls, self.overlapped = 0, None

        def integrate(self, *args, **kw):
            super().integrate(*args, **kw)
            with self.cond:
                self.cond.notify_all()

        def live_mesh(self):
            self.calls += 1
            if self.calls == 1:
                start = self.integrated
                with self.cond:
                    self.overlapped = self.cond.wait_for(lambda: self.integrated >= start + 2, timeout=60)
            return super().live_mesh()

    return Stalling


# the mesher does not depend on the fuser; torch_tsdf meshing beside integration: tests/plugins/fusers/test_live_mesh.py
@pytest.mark.parametrize("fuser", ["open3d", pytest.param("torch_tsdf", marks=pytest.mark.slow)])
def test_a_slow_extraction_does_not_hold_integration_back(fuser):
    base = type(build("fuser", fuser))
    reference = _run(base(), parallel=False)               # no observer: no meshing during the run
    stalling, seen = _stalling(base)(), _Meshes()
    res = _run(stalling, observers=[seen], mesh_every=1)
    assert stalling.overlapped                             # two keyframes were fused during one extraction
    assert [m.keyframe.keyframe_id for m in res.mapped] == [m.keyframe.keyframe_id for m in reference.mapped]
    assert len(res.mapped) >= 4 and stalling.integrated == len(res.mapped)
    assert 1 <= seen.count <= len(res.mapped) and seen.threads == {"smapkit-mesher"}
    _same_mesh(res.mesh, reference.mesh)                   # the final mesh: the full extraction's


@pytest.mark.parametrize("fuser", ["open3d", "torch_tsdf"])
def test_meshing_at_a_fixed_rate(fuser):
    seen = _Meshes()
    res = _run(build("fuser", fuser), observers=[seen], mesh_every=0, mesh_every_s=0.01)
    assert 1 <= seen.count <= len(res.mapped)
    assert res.timings_ms["meshing"] > 0


class _Plain(Fuser):
    """A fuser without live_mesh (not safe beside integrate): meshed in the fusion thread."""

    def __init__(self):
        self.inner = build("fuser", "open3d")

    def integrate(self, *args, **kw):
        self.inner.integrate(*args, **kw)

    def extract_mesh(self):
        return self.inner.extract_mesh()


def test_a_fuser_without_live_mesh_is_meshed_by_the_fusion_thread():
    seen = _Meshes()
    res = _run(_Plain(), observers=[seen], mesh_every=2)
    assert seen.count == len(res.mapped) // 2 and seen.threads == {"smapkit-fusion"}


def test_sequential_mode_meshes_inline_and_keeps_its_outputs():
    seen = _Meshes()
    quiet = _run(build("fuser", "torch_tsdf"), parallel=False)
    res = _run(build("fuser", "torch_tsdf"), parallel=False, observers=[seen], mesh_every=1)
    assert seen.count == len(res.mapped) and seen.threads == {threading.main_thread().name}
    _same_mesh(res.mesh, quiet.mesh)


def test_a_failing_live_mesh_is_a_fuser_fault():
    class Failing(type(build("fuser", "torch_tsdf"))):
        def live_mesh(self):
            raise RuntimeError("boom in live_mesh")

    res = _run(Failing(), observers=[_Meshes()], mesh_every=1)
    assert res.faults["counts"]["fuser"] >= 1 and len(res.mapped) >= 4 and len(res.mesh.triangles) > 0
