"""Plugin discovery through entry points, one mechanism for built-in and third-party plugins.

Each stage group maps to an entry-point group (the contract: docs/architecture.md, "Entry
points and plugin specs"). An entry point names a :class:`~smapkit.core.interfaces.PluginSpec`.
Loading is lazy (on the first question about a group); a plugin whose import fails is skipped
with a warning that names it.
"""
from __future__ import annotations

import dataclasses
import importlib
import logging
import warnings
from importlib.metadata import EntryPoint, entry_points
from typing import Any, Callable, Iterable

from smapkit.core.errors import PluginError
from smapkit.core.interfaces import PluginSpec

log = logging.getLogger(__name__)

#: config group -> entry-point group
GROUPS: dict[str, str] = {
    "dataset": "smapkit.datasets",
    "tracker": "smapkit.trackers",
    "keyframes": "smapkit.keyframe_selectors",
    "completer": "smapkit.depth_completers",
    "mvs": "smapkit.mvs",
    "fuser": "smapkit.fusers",
}

#: groups that are not run stages: trainable models of ``python -m smapkit.train``
EXTRA_GROUPS: dict[str, str] = {"model": "smapkit.models"}


def resolve_target(target: Callable[..., Any] | str) -> Callable[..., Any]:
    if callable(target):
        return target
    module, _, attr = target.partition(":")
    obj: Any = importlib.import_module(module)
    for part in attr.split("."):
        obj = getattr(obj, part)
    return obj


class Registry:
    """Installed plugins by config group.

    Args:
        discover: returns the entry points of an entry-point group; defaults to the
            installed distributions' metadata (tests may pass their own).
    """

    def __init__(self, discover: Callable[[str], Iterable[EntryPoint]] | None = None) -> None:
        self._discover = discover or (lambda group: entry_points(group=group))
        self._specs: dict[str, dict[str, PluginSpec]] = {}
        self.broken: dict[str, dict[str, str]] = {}

    def specs(self, group: str) -> dict[str, PluginSpec]:
        """``{name: spec}`` of the loadable plugins of ``group`` (sorted by name)."""
        entry_group = GROUPS.get(group) or EXTRA_GROUPS.get(group)
        if entry_group is None:
            raise PluginError(f"unknown plugin group '{group}'; groups: {', '.join({**GROUPS, **EXTRA_GROUPS})}")
        if group not in self._specs:
            found: dict[str, PluginSpec] = {}
            self.broken[group] = {}
            for ep in sorted(self._discover(entry_group), key=lambda e: e.name):
                try:
                    spec = ep.load()
                    if not isinstance(spec, PluginSpec):
                        raise TypeError(f"entry point gives {type(spec).__name__}, not a PluginSpec")
                    if spec.name != ep.name:
                        raise ValueError(f"entry point is called '{ep.name}' but its spec says '{spec.name}'")
                    if not dataclasses.is_dataclass(spec.config):
                        raise TypeError("its config is not a dataclass")
                except Exception as exc:  # a broken plugin must not take the others down
                    self.broken[group][ep.name] = f"{type(exc).__name__}: {exc}"
                    warnings.warn(f"smapkit: skipping {group} plugin '{ep.name}' ({ep.value}): "
                                  f"{type(exc).__name__}: {exc}", RuntimeWarning, stacklevel=2)
                    continue
                if ep.name in found:
                    warnings.warn(f"smapkit: {group} plugin '{ep.name}' is installed twice; keeping "
                                  f"the first", RuntimeWarning, stacklevel=2)
                    continue
                found[ep.name] = spec
            self._specs[group] = found
        return self._specs[group]

    def get(self, group: str, name: str) -> PluginSpec:
        """The spec of plugin ``name``; a PluginError lists the available ones."""
        specs = self.specs(group)
        if name not in specs:
            extra = f" ({name} is installed but broken: {self.broken[group][name]})" \
                if name in self.broken.get(group, {}) else ""
            raise PluginError(f"unknown {group} '{name}'{extra}; available: {', '.join(specs) or 'none'}")
        return specs[name]

    def spec_for_config(self, group: str, config_type: type) -> PluginSpec:
        """The spec whose config dataclass is ``config_type`` (or a subclass of it)."""
        matches = [s for s in self.specs(group).values() if config_type is s.config]
        if not matches:
            matches = [s for s in self.specs(group).values() if issubclass(config_type, s.config)]
        if len(matches) != 1:
            raise PluginError(f"the {group} config of type {config_type.__name__} matches "
                              f"{len(matches)} installed plugins; expected exactly one")
        return matches[0]

    def build(self, group: str, name: str, config: Any) -> Any:
        """Instantiate plugin ``name`` from its config dataclass instance."""
        spec = self.get(group, name)
        return resolve_target(spec.target)(config)

    def declaring(self, group: str, name: str) -> list[str]:
        """Names of ``group``'s plugins whose target is a class declaring the capability
        attribute ``name`` true (e.g. completers with ``provides_decoder_features``), for
        messages and the suites; resolving a ``"module:attr"`` target imports its module, and
        one that fails to import is left out."""
        found = []
        for plugin, spec in self.specs(group).items():
            try:
                target = resolve_target(spec.target)
            except Exception:   # an import error is the plugin's, reported when it is built
                continue
            if isinstance(target, type) and getattr(target, name, False) is True:
                found.append(plugin)
        return found

    def register_configs(self) -> None:
        """Store every plugin's config dataclass in Hydra's ConfigStore as ``group/name``."""
        from hydra.core.config_store import ConfigStore

        cs = ConfigStore.instance()
        for group in GROUPS:
            for name, spec in self.specs(group).items():
                cs.store(group=group, name=name, node=spec.config)

    def describe(self) -> str:
        """A plain-text listing of every group's plugins with their descriptions."""
        lines = []
        for group in GROUPS:
            lines.append(f"{group}:")
            for name, spec in self.specs(group).items():
                lines.append(f"  {name:<14} {spec.description}")
            for name, why in self.broken.get(group, {}).items():
                lines.append(f"  {name:<14} BROKEN: {why}")
        return "\n".join(lines)


_DEFAULT: Registry | None = None


def default_registry() -> Registry:
    """The process-wide registry over installed entry points."""
    global _DEFAULT
    if _DEFAULT is None:
        _DEFAULT = Registry()
    return _DEFAULT
