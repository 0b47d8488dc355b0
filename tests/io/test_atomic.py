"""smapkit.io.atomic: a file or folder appears whole or not at all."""
import json
import os
import subprocess
import sys

import numpy as np
import pytest

from smapkit.io.atomic import atomic_path, atomic_write_bytes, atomic_write_text, remove_stale_temps, temp_path


def _leftovers(folder):
    return sorted(p.name for p in folder.iterdir() if ".tmp-" in p.name)


def test_write_bytes_and_text_create_parents_and_replace(tmp_path):
    target = tmp_path / "a" / "b" / "out.bin"
    atomic_write_bytes(target, b"first")
    assert target.read_bytes() == b"first"
    atomic_write_bytes(target, b"second")
    assert target.read_bytes() == b"second"
    atomic_write_text(tmp_path / "t.json", json.dumps({"x": "é"}))
    assert json.loads((tmp_path / "t.json").read_text(encoding="utf-8")) == {"x": "é"}
    assert _leftovers(target.parent) == [] and _leftovers(tmp_path) == []


def test_failure_keeps_the_old_file_and_leaves_no_temp(tmp_path):
    target = tmp_path / "metrics.json"
    target.write_text("old")
    with pytest.raises(RuntimeError):
        with atomic_path(target) as tmp:
            tmp.write_text("half a file")
            raise RuntimeError("killed mid-write")
    assert target.read_text() == "old"
    assert _leftovers(tmp_path) == []


def test_failure_without_an_old_file_leaves_nothing(tmp_path):
    with pytest.raises(ValueError):
        with atomic_path(tmp_path / "new.txt") as tmp:
            tmp.write_text("partial")
            raise ValueError
    assert list(tmp_path.iterdir()) == []


def test_temp_path_is_hidden_unique_and_keeps_the_suffix(tmp_path):
    a, b = temp_path(tmp_path / "x.npy"), temp_path(tmp_path / "x.npy")
    assert a != b and a.parent == tmp_path
    assert a.name.startswith(f".x.npy.tmp-{os.getpid()}-") and a.suffix == ".npy"


def test_np_save_and_cv2_imwrite_targets(tmp_path):
    cv2 = pytest.importorskip("cv2")
    with atomic_path(tmp_path / "arr.npy") as tmp:
        np.save(tmp, np.arange(5))          # np.save would append .npy to another suffix
    np.testing.assert_array_equal(np.load(tmp_path / "arr.npy"), np.arange(5))
    img = np.full((4, 5), 7, np.uint16)
    with atomic_path(tmp_path / "depth.png") as tmp:
        assert cv2.imwrite(str(tmp), img)
    np.testing.assert_array_equal(cv2.imread(str(tmp_path / "depth.png"), cv2.IMREAD_UNCHANGED), img)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["arr.npy", "depth.png"]


def test_torch_save_target(tmp_path):
    torch = pytest.importorskip("torch")
    with atomic_path(tmp_path / "w.pt", fsync=True) as tmp:
        torch.save({"a": torch.ones(3)}, tmp)
    assert torch.equal(torch.load(tmp_path / "w.pt")["a"], torch.ones(3))
    assert _leftovers(tmp_path) == []


def test_folder_appears_whole(tmp_path):
    root = tmp_path / "scene"
    with atomic_path(root) as tmp:
        (tmp / "color").mkdir(parents=True)
        (tmp / "color" / "0.txt").write_text("x")
        assert not root.exists()            # nothing at the destination until the end
    assert (root / "color" / "0.txt").read_text() == "x"
    with pytest.raises(OSError):
        with atomic_path(root) as tmp:
            tmp.mkdir()
            (tmp / "partial").write_text("y")
            raise OSError("disk full")
    assert (root / "color" / "0.txt").is_file() and not (root / "partial").exists()
    assert _leftovers(tmp_path) == []


def test_folder_overwrite_policies(tmp_path):
    root = tmp_path / "seq"
    root.mkdir()                            # an empty folder is always replaced
    with atomic_path(root, overwrite=False) as tmp:
        tmp.mkdir()
        (tmp / "a").write_text("1")
    assert (root / "a").read_text() == "1"
    with pytest.raises(FileExistsError, match="appeared while writing"):
        with atomic_path(root, overwrite=False) as tmp:
            tmp.mkdir()
            (tmp / "b").write_text("2")
    assert sorted(p.name for p in root.iterdir()) == ["a"]
    with atomic_path(root, overwrite=True) as tmp:  # a stale, incomplete folder is replaced
        tmp.mkdir()
        (tmp / "c").write_text("3")
    assert sorted(p.name for p in root.iterdir()) == ["c"]
    assert _leftovers(tmp_path) == []


def test_file_no_overwrite(tmp_path):
    (tmp_path / "f").write_text("old")
    with pytest.raises(FileExistsError):
        with atomic_path(tmp_path / "f", overwrite=False) as tmp:
            tmp.write_text("new")
    assert (tmp_path / "f").read_text() == "old" and _leftovers(tmp_path) == []


def test_killed_writer_leaves_the_old_file(tmp_path):
    target = tmp_path / "out.bin"
    target.write_bytes(b"old")
    code = ("import os, sys; from smapkit.io.atomic import atomic_path\n"
            f"with atomic_path({str(target)!r}) as tmp:\n"
            "    tmp.write_bytes(b'partial'); os._exit(9)\n")
    assert subprocess.run([sys.executable, "-c", code]).returncode == 9
    assert target.read_bytes() == b"old"
    stale = _leftovers(tmp_path)
    assert len(stale) == 1                  # a kill -9 leftover, cleared by remove_stale_temps
    assert remove_stale_temps(tmp_path, "out.bin") == 1
    assert _leftovers(tmp_path) == []


def test_remove_stale_temps_keeps_live_writers(tmp_path):
    live = tmp_path / f".scene.tmp-{os.getpid()}-0000abcd"
    dead = tmp_path / ".scene.tmp-999999999-deadbeef"
    live.mkdir()
    dead.mkdir()
    (dead / "x").write_text("x")
    assert remove_stale_temps(tmp_path, "scene") == 1
    assert live.exists() and not dead.exists()
