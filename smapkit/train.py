"""``python -m smapkit.train +model=NAME [overrides]``: train a network on posed RGB-D tuples.

A generic loop (Hydra app, primary config ``conf/train.yaml``): the model comes from an
installed ``smapkit.models`` entry point whose target builds a
:class:`~smapkit.training.task.TrainingTask` (the network plugin supplies its modules and
loss; this app supplies data, optimisation, checkpoints, validation and multi-process
training), so a third-party network trains with the same app. Data are tuples chosen by the
run-time keyframe rules (``data.tracker``, ``data.keyframes``) from any dataset whose loader
has random access (:mod:`smapkit.training.tuples`): the synthetic world's training export
(``python -m smapkit.world.training``), ScanNet exports, a user's posed RGB-D folder.

Outputs in ``train.out_dir`` (default: the Hydra run folder): ``checkpoint.pt`` (modules,
optimizer, scheduler, step, RNG states; written atomically every ``checkpoint_every``
steps), ``weights.pt`` (latest export, what the plugins load), ``best.pt`` (best validation
AbsRel), ``history.json`` and ``history.png`` (loss and validation curves). Rerunning with
the same ``train.out_dir`` resumes from ``checkpoint.pt``; a resumed run reproduces the
uninterrupted one (same seed, CPU).

Multi-process (``torchrun --nproc_per_node=N -m smapkit.train ...``): each rank takes its
share of every batch and gradients are averaged over ranks before each step (what
DistributedDataParallel does, without its bucketing); rank 0 validates and writes files.

This module is the command; the contract is :mod:`smapkit.training.task`, the config
:mod:`smapkit.training.config`, the loop :mod:`smapkit.training.loop`.
"""
from __future__ import annotations

import logging
import sys
from pathlib import Path

from smapkit.core.errors import SmapkitError
from smapkit.training.config import PRIMARY_CONFIG, base_model, model_choice, register_train_schema
from smapkit.training.loop import train


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    argv = [a[1:] if a.startswith("+model=") else a for a in argv]
    from smapkit.mapping.config import CONF_DIR

    names = register_train_schema()
    choice = model_choice(argv)
    presets = sorted(p.stem for p in (Path(CONF_DIR) / "model").glob("*.yaml"))
    for one in (choice.split(",") if choice is not None else []):  # a sweep lists several (-m)
        if one not in names and one not in presets:
            print(f"smapkit.train: error: unknown model '{one}'; available: {', '.join(names + presets)}",
                  file=sys.stderr)
            return 2

    import hydra
    from hydra.core.hydra_config import HydraConfig
    from omegaconf import OmegaConf

    status = {"code": 0}

    @hydra.main(config_path=str(CONF_DIR), config_name=PRIMARY_CONFIG, version_base=None)
    def app(cfg) -> None:
        out = Path(cfg.train.out_dir).expanduser() if cfg.train.out_dir else Path(HydraConfig.get().runtime.output_dir)
        runtime_choice = HydraConfig.get().runtime.choices.get("model")
        OmegaConf.set_struct(cfg, False)
        cfg.model_name = base_model(runtime_choice, names)
        try:
            train(cfg, out)
        except SmapkitError as exc:
            print(f"smapkit.train: error: {exc}", file=sys.stderr)
            status["code"] = 2
            return
        print(f"smapkit.train: weights in {out / 'weights.pt'}")

    sys.argv = [sys.argv[0]] + argv
    app()
    return status["code"]


if __name__ == "__main__":
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(levelname)s %(message)s")
    sys.exit(main())
