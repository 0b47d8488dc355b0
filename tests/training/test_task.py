"""The TrainingTask contract's class methods, read before a task is built (the lent-GPU recipe)."""
from __future__ import annotations

import pytest

from smapkit.core.errors import SmapkitError
from smapkit.training.task import TrainingTask, task_class


def test_a_task_without_shipped_weights_starts_only_from_a_file(tmp_path):
    own = tmp_path / "own.pt"
    own.write_bytes(b"x")
    assert TrainingTask.starting_weights(str(own), "--init") == own
    for weights, why in (("shipped", "ships no weights"), (str(tmp_path / "none.pt"), "not found")):
        with pytest.raises(SmapkitError, match=why) as err:
            TrainingTask.starting_weights(weights, "--init")
        assert str(err.value).startswith("--init: ")
    assert TrainingTask.init_overrides(own) == []


def test_each_installed_model_names_its_shipped_file_and_extra_overrides(tmp_path):
    from smapkit_plugins.networks.checkpoint import WEIGHTS_DIR
    from smapkit_plugins.networks.training import SpaTask

    assert task_class("spa") is SpaTask
    shipped = {name: task_class(name).starting_weights("shipped", "--init")
               for name in ("completion", "simplerecon", "spa")}
    assert shipped == {"completion": WEIGHTS_DIR / "spa.pt", "simplerecon": WEIGHTS_DIR / "simplerecon.pt",
                       "spa": WEIGHTS_DIR / "spa.pt"}
    init = tmp_path / "init.pt"
    assert task_class("spa").init_overrides(init) == [f"model.completion_weights={init}"]
    assert task_class("completion").init_overrides(init) == task_class("simplerecon").init_overrides(init) == []
