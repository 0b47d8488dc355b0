"""``python -m smapkit [overrides]``: run the configured mapping system.

Extra switches, read before Hydra sees the command line:
  --plugins   list the installed plugins with their descriptions and exit
  --debug     show Python tracebacks for user errors too
Exit status: 0 done; 2 a user error (unknown plugin, malformed override, bad data: one
line); 128 + the signal's number when stopped by a signal (130 SIGINT / Ctrl-C, 143 SIGTERM,
129 SIGHUP): reading frames stops, the queued keyframes are mapped within
``pipeline.grace_s`` seconds, every output is written (``"interrupted": true`` and
``"signal"`` in ``metrics.json``), and a second signal drops the queue; 1 a crash (a stage
that failed under the fault policy, or any other error): the outputs built so far are
written and one line names the plugin and the keyframe.
"""
from __future__ import annotations

import logging
import os
import signal
import sys
import threading
from contextlib import contextmanager
from pathlib import Path

from smapkit.mapping.config import (CONF_DIR, PRIMARY_CONFIG, check_composes, normalise_overrides, register_schema,
                            validate_overrides)
from smapkit.check import hint_for
from smapkit.core.errors import SmapkitError
from smapkit.core.registry import default_registry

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
        return _fail(f"config folder {CONF_DIR} is missing; reinstall smapkit (pip install smapkit, "
                     f"or pip install -e . in its source tree)")

    import hydra
    from hydra.core.hydra_config import HydraConfig

    status = {"code": 0}

    @hydra.main(config_path=str(CONF_DIR), config_name=PRIMARY_CONFIG, version_base=None)
    def app(cfg) -> None:
        from smapkit.mapping.policy import StageError, StopRequest
        from smapkit.mapping.runner import run

        output_dir = Path(HydraConfig.get().runtime.output_dir)
        stop = StopRequest()
        try:
            with _stop_signals(stop):
                metrics = run(cfg, output_dir, registry, stop=stop)
        except SetupInterrupted as exc:
            log.warning("%s before mapping began: nothing to write", exc.signal_name)
            print(f"smapkit: stopped by {exc.signal_name} before mapping began", file=sys.stderr)
            status["code"] = 128 + exc.signal_number
            return
        except SmapkitError as exc:
            if debug:
                raise
            log.error("%s", exc)
            status["code"] = _fail(str(exc) + hint_for(exc, overrides))
            return
        except StageError as exc:
            log.error("%s", exc)
            print(f"smapkit: error: {exc}; the outputs built so far are in {output_dir}", file=sys.stderr)
            status["code"] = 1
            return
        except Exception as exc:
            if debug:
                raise
            log.exception("crash")
            print(f"smapkit: crash: {type(exc).__name__}: {exc} (traceback in {output_dir / 'smapkit.log'}); "
                  f"the outputs built so far are in {output_dir}", file=sys.stderr)
            status["code"] = 1
            return
        _print_summary(metrics, output_dir)
        if stop.count:  # outputs are written, but the run was told to stop
            status["code"] = 128 + int(getattr(signal, stop.reason or "SIGINT", signal.SIGINT))

    sys.argv = [sys.argv[0]] + argv
    app()
    if any(t.name.startswith("smapkit-") and t.is_alive() for t in threading.enumerate()):
        # a keyframe abandoned in MVS after a stop: its thread may sit in native code (torch),
        # which aborts the interpreter's shutdown; the outputs are written, so leave now
        logging.shutdown()
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(status["code"])
    return status["code"]


STOP_SIGNALS = ("SIGINT", "SIGTERM", "SIGHUP")


class SetupInterrupted(KeyboardInterrupt):
    """A stop signal that came before the pipeline started (building stages, rendering)."""

    def __init__(self, signal_number: int) -> None:
        self.signal_number = signal_number
        self.signal_name = signal.Signals(signal_number).name
        super().__init__(self.signal_name)


@contextmanager
def _stop_signals(stop):
    """SIGINT, SIGTERM and SIGHUP become stop requests of the running pipeline (the first:
    map what is queued and write; the second: drop the queue). Before the pipeline runs they
    abort at once; while the outputs are written they are counted and the writing goes on.
    Only the main thread can own signal handlers; elsewhere (a launcher's worker thread)
    the defaults stay."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def handler(signum, frame):
        stop.request(signal.Signals(signum).name)
        if stop.phase == "setup":
            raise SetupInterrupted(signum)

    saved = {}
    for name in STOP_SIGNALS:
        if hasattr(signal, name):
            saved[name] = signal.signal(getattr(signal, name), handler)
    try:
        yield
    finally:
        for name, previous in saved.items():
            signal.signal(getattr(signal, name), previous)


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
