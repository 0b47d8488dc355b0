"""benchmarks/bench_common.py: the commit a report names."""
import subprocess


def test_a_failed_git_status_is_not_read_as_clean(load_script, monkeypatch, tmp_path):
    common = load_script("bench_common")
    real = subprocess.run

    def fake(cmd, **kw):
        if cmd[:2] == ["git", "status"]:
            return subprocess.CompletedProcess(cmd, 128, "", "fatal: index.lock exists")
        return real(cmd, **kw)

    monkeypatch.setattr(common.subprocess, "run", fake)
    assert common.git_commit().endswith("+unchecked")
    assert common.git_commit(tmp_path) == "unknown"      # not a git work tree
