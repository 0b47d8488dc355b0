"""``python -m smapkit [overrides]``: run the configured mapping system.

Extra switches, read before Hydra sees the command line:
  --plugins   list the installed plugins with their descriptions and exit
  --debug     show Python tracebacks for user errors too
User errors (unknown plugin, malformed override, bad data) print one line and exit 2.
Ctrl-C stops reading frames, maps what is queued, writes every output and exits 130.
"""
from __future__ import annotations

import logging
import sys
from pathlib import Path

from smapkit.config import (CONF_DIR, PRIMARY_CONFIG, check_composes, normalise_overrides, register_schema,
                            validate_overrides)
from smapkit.errors import SmapkitError
from smapkit.registry import default_registry

log = logging.getLogger("smapkit")


def _fail(message: str) -> int:
    print(f"smapkit: error: {message}", file=sys.stderr)
    return 2


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    debug = "--debug" in argv
    argv = [a for a in argv if a != "--debug"]
    registry = default_registry()
    if "--plugins" in argv:
        print(registry.describe())
        return 0
    argv = normalise_overrides(argv)
    overrides = [a for a in argv if "=" in a and not a.startswith("-")]
    try:
        validate_overrides(overrides, registry)
        register_schema(registry)
        check_composes(overrides)
    except SmapkitError as exc:
        return _fail(str(exc))
    if not CONF_DIR.is_dir():
        return _fail(f"config folder {CONF_DIR} is missing; install smapkit from its source "
                     f"tree with `pip install -e .`")

    import hydra
    from hydra.core.hydra_config import HydraConfig

    status = {"code": 0}

    @hydra.main(config_path=str(CONF_DIR), config_name=PRIMARY_CONFIG, version_base=None)
    def app(cfg) -> None:
        from smapkit.runner import run

        output_dir = Path(HydraConfig.get().runtime.output_dir)
        try:
            metrics = run(cfg, output_dir, registry)
        except SmapkitError as exc:
            if debug:
                raise
            log.error("%s", exc)
            status["code"] = _fail(str(exc))
            return
        _print_summary(metrics, output_dir)
        if metrics.get("interrupted"):
            status["code"] = 130  # outputs are written, but the run did not finish

    sys.argv = [sys.argv[0]] + argv
    app()
    return status["code"]


def _print_summary(metrics: dict, output_dir: Path) -> None:
    parts = [f"{metrics.get('frames', 0)} frames", f"{metrics.get('keyframes', 0)} keyframes"]
    if "trajectory" in metrics:
        parts.append(f"ATE {metrics['trajectory']['ate_rmse_m']:.4f} m")
    if "depth" in metrics:
        parts.append(f"AbsRel {metrics['depth']['abs_rel']:.4f}")
    if "mesh" in metrics:
        parts.append(f"F-score {metrics['mesh']['fscore']:.3f}")
    timing = metrics.get("timing_ms", {})
    if "fps" in timing:
        parts.append(f"{timing['fps']:.1f} FPS")
    print(f"smapkit: {', '.join(parts)} -> {output_dir}")


if __name__ == "__main__":
    sys.exit(main())
