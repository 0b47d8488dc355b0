"""``python -m smapkit.check dataset=NAME dataset.path=PATH [dataset.OPTION=...]``: validate a
recording before mapping it, and say what is wrong and how to fix it.

Checks, each reported as OK, WARN or FAIL with a fix:

- layout: the loader reads the folder (its one-line error otherwise, with the expected layout)
- frames: how many, and the documented skips (missing or unreadable files, bad rows)
- timestamps: frame rate, gaps, and units (seconds read as nanoseconds and the like)
- intrinsics: focal length (field of view), principal point, square pixels
- images: the first image's size and type
- depth and poses: depth units, and the pose convention by reprojecting one frame's depth into
  a neighbour under the given poses and under their inverses (camera-to-world expected)
- IMU: rate against the calibration, coverage of the frames, gravity magnitude (units) and
  gyroscope units
- scale: the depth range of an SfM model's sparse points (COLMAP), metres expected
- ground truth: how many frames have a pose
- motion: the ground truth's median speed and turn rate at the frame times; far beyond a
  hand-held or MAV camera's, the timestamps are likely not the recording's (a folder without
  ``timestamps.txt`` puts frame i at i / ``dataset.fps``), and the trackers' keyframe rules are
  in seconds

The exit status is 0 without failures, 1 with one, 2 for a bad command line.
"""
from __future__ import annotations

import sys
from typing import Optional

from smapkit.core.errors import SmapkitError


def main(argv: Optional[list[str]] = None) -> int:
    from smapkit.datasets.checks import Report, check_dataset
    from smapkit.mapping.config import compose_config
    from smapkit.mapping.runner import build_dataset

    argv = list(sys.argv[1:] if argv is None else argv)
    if not argv or any(a in ("-h", "--help") for a in argv):
        print(__doc__.strip())
        return 0 if argv else 2
    overrides = [a for a in argv if "=" in a]
    if not any(o.lstrip("+").startswith("dataset=") for o in overrides):
        print("smapkit.check: error: name the loader, e.g. dataset=euroc dataset.path=/data/V1_01_easy",
              file=sys.stderr)
        return 2
    try:
        cfg = compose_config(overrides)
    except SmapkitError as exc:
        print(f"smapkit.check: error: {exc}", file=sys.stderr)
        return 2
    name = next(o.split("=", 1)[1] for o in overrides if o.lstrip("+").startswith("dataset="))
    print(f"smapkit.check: dataset={name} path={cfg.dataset.get('path', '?')}")
    try:
        dataset = build_dataset(cfg)
    except SmapkitError as exc:
        report = Report()
        report.add("FAIL", "layout", str(exc), "the message names the file; the loader's layout is in "
                                               "`python -m smapkit --plugins` and the README")
        print(report.text())
        return 1
    try:
        report = check_dataset(dataset)
    except SmapkitError as exc:  # a frame that fails while being read
        report = Report()
        report.add("FAIL", "frames", str(exc))
    print(report.text())
    return 1 if report.failures else 0


def hint_for(exc: Exception, overrides: list[str]) -> str:
    """The pointer a loader's one-line DataError gets on the command line."""
    from smapkit.core.errors import DataError

    dataset = [o for o in overrides if o.lstrip("+").split("=", 1)[0].split(".")[0] == "dataset"]
    if not isinstance(exc, DataError) or not dataset:
        return ""
    return f" (a full report of the recording: python -m smapkit.check {' '.join(dataset)})"


if __name__ == "__main__":
    sys.exit(main())
