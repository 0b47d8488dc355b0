"""Every installed plugin of a stage runs that stage's shared suite (smapkit.testing)."""
from smapkit.registry import default_registry
from smapkit.testing import SUITES

for _group, _suite in SUITES.items():
    for _name in sorted(default_registry().specs(_group)):
        _cls = type(f"Test{_suite.__name__}_{_name}", (_suite,), {"plugin": _name})
        globals()[_cls.__name__] = _cls
