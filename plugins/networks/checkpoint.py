"""Weights files: one ``torch.save`` dict holding named modules with their configs.

Format (``FORMAT``)::

    {"format": "smapkit-weights-1",
     "modules": {"completion": {"class": "CompletionNet", "config": {...}, "state_dict": {...}},
                 "mvs": {"class": "MVSNet", "config": {...}, "state_dict": {...}}},
     "meta": {...}}            # training stage, steps, data, validation metrics

A plugin rebuilds the network from the stored config, so a file always loads into the
architecture it was trained with. ``"shipped"`` names the default file under ``weights/``.
"""
from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any

import torch

from smapkit.core.errors import MissingWeightsError, SmapkitError
from smapkit.io.atomic import atomic_path

FORMAT = "smapkit-weights-1"


def _weights_dir() -> Path:
    """The folder of the ``smapkit_weights`` package (the repository's ``weights/``)."""
    import importlib.util

    spec = importlib.util.find_spec("smapkit_weights")
    if spec is not None and spec.submodule_search_locations:
        return Path(list(spec.submodule_search_locations)[0])
    return Path(__file__).resolve().parents[2] / "weights"


WEIGHTS_DIR = _weights_dir()


def resolve_weights(weights: str, shipped_name: str, who: str) -> Path:
    """Path of ``weights``: ``"shipped"`` is ``weights/<shipped_name>``; another path is taken as
    given, or, when relative and absent there, under ``weights/`` (the ablation presets name
    ``ablations/<name>.pt``). A missing file is one SmapkitError line that says how to get it."""
    if weights == "shipped":
        path = WEIGHTS_DIR / shipped_name
    else:
        path = Path(weights).expanduser()
        if not path.is_file() and not path.is_absolute() and (WEIGHTS_DIR / path).is_file():
            path = WEIGHTS_DIR / path
    if not path.is_file():
        group = who.split("=")[0]
        if weights.startswith("ablations/"):
            preset = Path(weights).stem
            raise MissingWeightsError(WEIGHTS_DIR / weights,
                                      f"{who}: weights file {WEIGHTS_DIR / weights} not found: this ablation preset is not "
                                      f"trained yet (`python benchmarks/ablation_weights.py --presets {preset} ...` trains "
                                      f"it at the shipped presets' budget; or `python -m smapkit.train +model={preset} ...`, "
                                      f"then copy its weights.pt there or pass {group}.weights=PATH)")
        raise MissingWeightsError(path, f"{who}: weights file {path} not found (train it with `python -m smapkit.train`, "
                           f"then pass {group}.weights=PATH)")
    return path


def save_weights(path: Path, modules: dict[str, torch.nn.Module], meta: dict | None = None) -> None:
    """Write ``modules`` (each with a dataclass ``cfg`` attribute) to ``path`` atomically."""
    blob = {"format": FORMAT, "meta": meta or {},
            "modules": {name: {"class": type(m).__name__, "config": dataclasses.asdict(m.cfg),
                               "state_dict": {k: v.detach().cpu() for k, v in m.state_dict().items()}}
                        for name, m in modules.items()}}
    with atomic_path(path) as tmp:
        torch.save(blob, tmp)


def read_weights(path: Path) -> dict[str, Any]:
    try:
        blob = torch.load(path, map_location="cpu", weights_only=False)
    except Exception as exc:  # truncated or not a torch file
        raise SmapkitError(f"{path}: not a readable weights file ({type(exc).__name__}: {exc})") from None
    if not isinstance(blob, dict) or blob.get("format") != FORMAT:
        raise SmapkitError(f"{path}: not a smapkit weights file (expected format {FORMAT})")
    return blob


def build_module(path: Path, name: str, module_cls: type, config_cls: type, who: str) -> torch.nn.Module:
    """The module ``name`` of weights file ``path`` as a ``module_cls`` in eval mode."""
    blob = read_weights(path)
    modules = blob["modules"]
    if name not in modules:
        raise SmapkitError(f"{who}: {path} holds {', '.join(modules) or 'no modules'}, not the "
                           f"'{name}' network ({module_cls.__name__}) this plugin needs")
    entry = modules[name]
    if entry.get("class") != module_cls.__name__:
        raise SmapkitError(f"{who}: {path} module '{name}' is a {entry.get('class')}, expected {module_cls.__name__}")
    fields = {f.name for f in dataclasses.fields(config_cls)}
    cfg = config_cls(**{k: tuple(v) if isinstance(v, list) else v for k, v in entry["config"].items() if k in fields})
    model = module_cls(cfg)
    try:
        model.load_state_dict(entry["state_dict"])
    except RuntimeError as exc:
        first = str(exc).strip().splitlines()[0]
        raise SmapkitError(f"{who}: {path} does not fit {module_cls.__name__}({cfg}): {first}") from None
    return model.eval()


def weights_meta(path: Path) -> dict:
    return dict(read_weights(path).get("meta", {}))


def describe(path: Path) -> str:
    """A Markdown summary of a weights file: modules, parameter counts, training meta."""
    blob = read_weights(Path(path))
    meta = blob.get("meta", {})
    lines = [f"### `{Path(path).name}`", ""]
    for name, entry in blob["modules"].items():
        n = sum(int(v.numel()) for v in entry["state_dict"].values() if v.dtype.is_floating_point)
        lines.append(f"- module `{name}`: {entry['class']}, {n:,} parameters and buffers")
    if meta:
        cfg = meta.get("config", {})
        data, train = cfg.get("data", {}), cfg.get("train", {})
        lines.append(f"- trained: model={meta.get('model')}, {meta.get('step')} steps of batch "
                     f"{train.get('batch_size')} on {meta.get('device')} ({meta.get('wall_s')} s of logged steps), "
                     f"{meta.get('train_tuples')} tuples from {meta.get('train_scenes')} scenes of {data.get('train')}, "
                     f"{data.get('width')}x{data.get('height')}, {data.get('train_sources') or data.get('num_sources')} "
                     f"training sources, seed {train.get('seed')}, torch {meta.get('torch')}")
        val = meta.get("validation")
        if val:
            lines.append(f"- validation ({data.get('val')}, {val.get('frames')} tuples, step {val.get('step')}): "
                         f"AbsDiff {val['abs_diff']:.4f} m, AbsRel {val['abs_rel']:.4f}, "
                         f"delta<1.25 {val['delta_1.25']:.3f}")
    return "\n".join(lines) + "\n"


def coarse_network(joint: Path, base: Path, out: Path) -> int:
    """Write ``out``: the weights file ``base`` with its ``mvs`` module replaced by the coarse
    network of ``joint`` (a run with a fine stage, ``+model=spa_fine_full``): the fine stage's
    tensors dropped and ``fine_hypotheses`` 0, so it loads wherever ``base``'s ``mvs`` does and
    costs what it costs. ``meta`` is ``joint``'s, with ``coarse_of`` naming it. Returns the
    number of tensors of the written ``mvs``. How ``weights/spa.pt`` is made from the training
    campaign's joint runs (``weights/README.md``)."""
    joint_blob, base_blob = read_weights(Path(joint)), read_weights(Path(base))
    for path, blob in ((joint, joint_blob), (base, base_blob)):
        if "mvs" not in blob["modules"]:
            raise SmapkitError(f"{path}: no 'mvs' module (holds {', '.join(blob['modules']) or 'none'})")
    mvs = dict(joint_blob["modules"]["mvs"])
    mvs["config"] = {**mvs["config"], "fine_hypotheses": 0}
    mvs["state_dict"] = {k: v for k, v in mvs["state_dict"].items() if not k.startswith("fine")}
    shapes = lambda sd: {k: tuple(v.shape) for k, v in sd.items()}   # noqa: E731
    have, expected = shapes(mvs["state_dict"]), shapes(base_blob["modules"]["mvs"]["state_dict"])
    if have != expected:
        differ = sorted(k for k in set(have) | set(expected) if have.get(k) != expected.get(k))
        raise SmapkitError(f"{joint}: its coarse network's tensors differ from {base}'s mvs ({len(differ)} names "
                           f"or shapes, first {differ[0]})")
    blob = {**base_blob, "modules": {**base_blob["modules"], "mvs": mvs},
            "meta": {**joint_blob.get("meta", {}), "coarse_of": str(joint)}}
    with atomic_path(Path(out)) as tmp:
        torch.save(blob, tmp)
    return len(mvs["state_dict"])


if __name__ == "__main__":
    import argparse

    parser = argparse.ArgumentParser(description="Describe weights files, or write a joint run's coarse network "
                                                 "into another file (--coarse-of).")
    parser.add_argument("files", nargs="*", type=Path, help="weights files to describe")
    parser.add_argument("--coarse-of", type=Path, help="a joint run's export (coarse network + fine stage)")
    parser.add_argument("--rest-of", type=Path, help="the file whose other modules (completion) the output keeps")
    parser.add_argument("--out", type=Path, help="where the coarse file goes")
    args = parser.parse_args()
    if args.coarse_of:
        if not (args.rest_of and args.out):
            parser.error("--coarse-of needs --rest-of and --out")
        print(f"wrote {args.out}: {coarse_network(args.coarse_of, args.rest_of, args.out)} mvs tensors")
    for path in args.files:
        print(describe(path))
