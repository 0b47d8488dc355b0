"""What every benchmark report starts with, written once: the command, date, commit and
machine header, the JSON + Markdown writing into ``benchmarks/results/``, and the progress
of a benchmark's outer loop (:mod:`smapkit.core.progress`: a bar on a terminal, else a log line
with the count and ETA every 10 s).

Benchmarks run as scripts (``python benchmarks/<name>.py``), so Python puts this folder on
the path and they import this module as ``bench_common``.
"""
from __future__ import annotations

import datetime
import json
import logging
import os
import platform
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
RESULTS = Path(__file__).resolve().parent / "results"


def git_commit(root: Path = ROOT) -> str:
    """Short hash of HEAD, ``+dirty`` when tracked files differ from it, ``+unchecked`` when git
    could not tell (its status failed); "unknown" outside git."""
    try:
        commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=root, capture_output=True,
                                text=True, timeout=30).stdout.strip()
        status = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"], cwd=root,
                                capture_output=True, text=True, timeout=30)
    except (OSError, subprocess.SubprocessError):
        return "unknown"
    if not commit:
        return "unknown"
    if status.returncode != 0:   # e.g. another git command holds the index lock: clean or not is unknown
        return commit + "+unchecked"
    return commit + ("+dirty" if status.stdout.strip() else "")


def machine() -> dict:
    """CPU count, platform, Python, torch (threads, CUDA device) and the 1-minute load average."""
    info = {"cpus": os.cpu_count(), "platform": platform.platform(), "processor": platform.processor(),
            "python": platform.python_version(), "load_average_1min": round(os.getloadavg()[0], 2)}
    try:
        import torch
        info.update({"torch": torch.__version__, "threads": torch.get_num_threads(),
                     "cuda": torch.cuda.get_device_name(0) if torch.cuda.is_available() else None})
    except ImportError:
        pass
    return info


def cpu_model() -> dict:
    """``{"cpu_model": /proc/cpuinfo's model name, "nproc": the CPUs this process may use}``."""
    model = "unknown"
    try:
        model = next((line.split(":", 1)[1].strip() for line in Path("/proc/cpuinfo").read_text().splitlines()
                      if line.startswith("model name")), model)
    except OSError:
        pass
    nproc = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    return {"cpu_model": model, "nproc": nproc}


def command_line(argv: list[str] | None = None) -> str:
    """``python SCRIPT ARGS`` of ``argv`` (default ``sys.argv``), the script relative to the checkout."""
    argv = sys.argv if argv is None else argv
    script = Path(argv[0])
    try:
        script = script.resolve().relative_to(ROOT)
    except ValueError:
        pass
    return " ".join(["python", str(script), *argv[1:]])


def header(command: str | None = None) -> dict:
    """``{"command", "date", "commit", "machine"}`` of this benchmark run (command: the script's argv)."""
    return {"command": command_line() if command is None else command,
            "date": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
            "commit": git_commit(), "machine": machine()}


def header_markdown(meta: dict) -> list[str]:
    """The header lines of a Markdown report from :func:`header`'s dict."""
    m = meta["machine"]
    torch_text = f", torch {m['torch']} with {m['threads']} threads" if "torch" in m else ""
    gpu = f", GPU {m['cuda']}" if m.get("cuda") else ", no GPU"
    return [f"Command: `{meta['command']}`  ", f"Date: {meta['date']}, commit {meta['commit']}  ",
            f"Machine: {m['cpus']} CPUs ({m['processor'] or m['platform']}), Python {m['python']}{torch_text}{gpu}; "
            f"1-minute load average {m['load_average_1min']} at the start (other jobs slow every timing)."]


def report_meta(note: str = "") -> dict:
    """:func:`header` with :func:`cpu_model`, for a report read with ``--note``: the reading
    goes below the table, so the recorded command line says ``--note TEXT``."""
    return header(command_line(without_note(sys.argv)) if note else None) | cpu_model()


def without_note(argv: list[str]) -> list[str]:
    """``argv`` with the value of ``--note`` (``--note TEXT`` or ``--note=TEXT``) replaced by ``TEXT``,
    whatever the note says (its own `` --`` included)."""
    out = list(argv)
    for i, a in enumerate(argv):
        if a == "--note" and i + 1 < len(argv):
            out[i + 1] = "TEXT"
        elif a.startswith("--note="):
            out[i] = "--note=TEXT"
    return out


def report_markdown(title: str, meta: dict, how: str, table: list[str], note: str = "") -> str:
    """A side-by-side report: title, :func:`header_markdown`, the CPU and how each run was made,
    the table's lines, and the reading (``--note``) when there is one."""
    return "\n".join([f"# {title}", "", *header_markdown(meta),
                      f"CPU model: {meta['cpu_model']}; `nproc` {meta['nproc']}. {how}", "",
                      *table, "", *(["## Reading", "", note, ""] if note else [])])


def write_results(out_dir: Path, name: str, result: dict, markdown: str) -> tuple[Path, Path]:
    """Write ``<name>.json`` and ``<name>.md`` into ``out_dir``; returns both paths."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    json_path, md_path = out_dir / f"{name}.json", out_dir / f"{name}.md"
    json_path.write_text(json.dumps(result, indent=2, default=str) + "\n")
    md_path.write_text(markdown if markdown.endswith("\n") else markdown + "\n")
    return json_path, md_path


def add_report_options(ap, name: str) -> None:
    """``--note`` (the reading, in words) and ``--summarise`` (write the report again from a
    saved ``<name>.json``) of a benchmark script."""
    ap.add_argument("--note", default="", help="what the numbers say, in words (goes into the report)")
    ap.add_argument("--summarise", type=Path, default=None,
                    help=f"write the report again from this {name}.json, with --note")


def rewrite_report(saved_json: Path, out_dir: Path, name: str, note: str, render) -> None:
    """The ``--summarise`` action: ``render(saved)`` (the Markdown of the saved results, their
    note replaced by ``note``) written beside them as ``<name>.md`` and ``<name>.json``."""
    saved = json.loads(Path(saved_json).read_text())
    saved["note"] = note
    write_results(out_dir, name, saved, render(saved))
    print(f"wrote {out_dir / (name + '.md')}")


def markdown_table(columns: list[str], rows: list[list]) -> list[str]:
    """A Markdown table: header, rule, one line per row (None shows as "-")."""
    def cell(v):
        if v is None:
            return "-"
        if isinstance(v, float):
            return f"{v:.4g}"
        return str(v).replace("|", "\\|")
    return (["| " + " | ".join(columns) + " |", "|" + "---|" * len(columns)]
            + ["| " + " | ".join(cell(v) for v in row) + " |" for row in rows])


def show_progress() -> None:
    """Let ``smapkit.core.progress``'s lines through in a script that logs only warnings, or nothing."""
    logger = logging.getLogger("smapkit.core.progress")
    if logger.level == logging.NOTSET:          # a script that silenced it keeps it silent
        logger.setLevel(logging.INFO)
    if not logging.getLogger().handlers:
        logging.basicConfig(format="%(asctime)s %(message)s")


def progress(total: int | None, desc: str, unit: str = "run"):
    """The :class:`smapkit.core.progress.Progress` of a benchmark loop: ``update()`` after each run."""
    from smapkit.core.progress import Progress

    show_progress()
    return Progress(total, desc, unit)


def track(items, desc: str, unit: str = "run", total: int | None = None):
    """``for item in track(runs, "vio"):``: :func:`smapkit.core.progress.track` with its lines shown."""
    from smapkit.core.progress import track as progress_track

    show_progress()
    return progress_track(items, total, desc, unit)


#: the confidence-weighted fuser (``fuser=torch_tsdf`` weighting pixels by the MVS confidence)
CONFIDENCE_WEIGHTED = ["fuser=torch_tsdf", "fuser.confidence_weight=true"]


def every_pixel_fused(confidence: float) -> list[str]:
    """Overrides that fuse every pixel (issue 24, lever 5): the check's unconfirmed pixels keep the
    network's depth at ``confidence``, which the confidence-weighted fuser uses as weight."""
    return [*CONFIDENCE_WEIGHTED, "mvs.refine_keep=true", f"mvs.unconfirmed_confidence={confidence}"]
