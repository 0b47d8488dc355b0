import dataclasses
import warnings
from importlib.metadata import EntryPoint

import pytest

from smapkit.core.errors import PluginError
from smapkit.core.interfaces import PluginSpec
from smapkit.core.registry import GROUPS, Registry


@dataclasses.dataclass
class _Cfg:
    x: int = 1


class _Thing:
    def __init__(self, config):
        self.config = config


GOOD = PluginSpec(name="good", config=_Cfg, description="a good plugin", target=_Thing)
NOT_A_SPEC = object()


def _registry(entries):
    def discover(group):
        return [EntryPoint(name=n, value=v, group=group) for g, n, v in entries if g == group]
    return Registry(discover)


def test_groups_are_the_design_contract():
    assert GROUPS == {"dataset": "smapkit.datasets", "tracker": "smapkit.trackers",
                      "keyframes": "smapkit.keyframe_selectors", "completer": "smapkit.depth_completers",
                      "mvs": "smapkit.mvs", "fuser": "smapkit.fusers"}


def test_loads_and_builds_a_plugin():
    reg = _registry([("smapkit.trackers", "good", f"{__name__}:GOOD")])
    assert list(reg.specs("tracker")) == ["good"]
    thing = reg.build("tracker", "good", _Cfg(x=5))
    assert isinstance(thing, _Thing) and thing.config.x == 5
    assert reg.spec_for_config("tracker", _Cfg) is GOOD


def test_broken_plugins_are_skipped_with_a_warning_naming_them():
    reg = _registry([("smapkit.mvs", "good", f"{__name__}:GOOD"),
                     ("smapkit.mvs", "missing", "no_such_module_xyz:SPEC"),
                     ("smapkit.mvs", "wrongtype", f"{__name__}:NOT_A_SPEC")])
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        specs = reg.specs("mvs")
    assert list(specs) == ["good"]
    text = " ".join(str(w.message) for w in caught)
    assert "'missing'" in text and "'wrongtype'" in text
    assert "BROKEN" in reg.describe()


def test_entry_point_name_must_match_spec_name():
    reg = _registry([("smapkit.fusers", "other", f"{__name__}:GOOD")])
    with pytest.warns(RuntimeWarning, match="spec says 'good'"):
        assert reg.specs("fuser") == {}


def test_unknown_plugin_lists_available():
    reg = _registry([("smapkit.fusers", "good", f"{__name__}:GOOD")])
    with pytest.raises(PluginError, match="unknown fuser 'nope'; available: good"):
        reg.get("fuser", "nope")
    with pytest.raises(PluginError, match="unknown plugin group"):
        reg.specs("nonsense")


def test_installed_reference_plugins_are_discovered():
    from smapkit.core.registry import default_registry
    reg = default_registry()
    assert {"synthetic", "euroc", "folder"} <= set(reg.specs("dataset"))
    assert "groundtruth" in reg.specs("tracker")
    assert "penalty" in reg.specs("keyframes")
    assert "planesweep" in reg.specs("mvs")
    assert "open3d" in reg.specs("fuser")
    assert not any(reg.broken.values()), reg.broken
