"""Settings of ``tracker=gtsam_vio`` and ``tracker=gtsam_vo`` (Hydra's ``tracker.*`` keys)."""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import List

from .backend import BackendConfig
from .frontend import FrontendConfig


@dataclass
class GtsamVioConfig:
    """GTSAM visual-inertial odometry: KLT frontend, IMU preintegration, sliding window."""

    frontend: FrontendConfig = field(default_factory=FrontendConfig)
    backend: BackendConfig = field(default_factory=BackendConfig)
    inertial: bool = True
    """Use the IMU (gtsam_vio); False is the visual-only gtsam_vo."""
    # keyframes
    kf_parallax_deg: float = 1.0
    """New keyframe when the median rotation-compensated parallax to the last one reaches this.
    1.5 / 2.0 against 1.0, full default runs on the tuning sequences 1e / 1m / 2e / 2m
    (benchmarks/results/vio_mapping_window.md): mean mesh F 0.697 / 0.718 against 0.754, though
    the tracker alone spends 35-50 % less in its sliding window (fewer keyframes): kept."""
    kf_min_tracked_ratio: float = 0.6
    """... or when fewer than this share of the last keyframe's tracks remain."""
    kf_max_interval_s: float = 0.5
    """... or after this long."""
    kf_min_interval_s: float = 0.09
    """Never sooner than this after the last keyframe."""
    map_keyframe_distance: float = 0.1
    """Keyframes go to the map at this pose distance (t + R, as tracker=groundtruth; 0 = all)."""
    # landmarks
    triangulate_after_solve: bool = True
    """A keyframe's new landmarks are triangulated at its solved pose, a second window solve
    (False: at its IMU-predicted pose, one solve). False, full default runs on the tuning
    sequences (benchmarks/results/vio_mapping_tracker.md): ATE 2.20 against 2.36 cm, but mesh
    F 0.709 against 0.754 (1e 0.536 against 0.747; the other three 0.000 to +0.028 better): kept.
    It saves a window update for most keyframes: a cProfile of the tracker alone on the default
    sequence counts 154 updates (28 ms each) for 87 keyframes, so one a keyframe would save
    about 1.9 of its 17.5 CPU seconds."""
    min_ray_angle_deg: float = 1.2
    """Triangulate a track once two of its window views see it at this angle."""
    max_triangulation_px: float = 2.0
    """Reprojection error allowed in every view of a new landmark."""
    min_depth_m: float = 0.1
    max_depth_m: float = 40.0
    # imu
    imu_noise_scale: float = 1.0
    """Multiplies the calibration's white-noise densities."""
    imu_bias_walk_scale: float = 1.0
    """Multiplies the calibration's bias random walks."""
    time_offset_s: float = 0.0
    """Camera-IMU time offset: IMU time = camera timestamp + offset."""
    # initialisation
    init_keyframes: int = 15
    """Keyframes of the moving-start window."""
    init_fallback_keyframes: int = 10
    """When structure from motion fails over the whole window, it is tried on this many of the
    newest keyframes (half the window when that is not fewer), then on half as many while at
    least ``init_min_keyframes`` (the scale checks below still apply)."""
    init_min_keyframes: int = 4
    """The shortest window tried: fast real footage (the shared HoloLens walk, 50-100 px of
    image motion a frame) keeps few tracks across 10 keyframes."""
    init_min_span_s: float = 4.0
    """... spanning at least this long (tuning seeds 0-2, 20 s, all difficulties: mean ATE
    4.7 cm with a 1 s / 10 keyframe window, 2.0 cm with 4 s / 15; 25 keyframes were a little
    better and started 1-2 s later on slow motion: a short window's scale sits in a flat
    valley, and the sliding window needs seconds to leave it)."""
    init_kf_parallax_deg: float = 1.5
    """Parallax between the initialisation window's keyframes."""
    init_ref_parallax_deg: float = 3.0
    """Parallax of the structure-from-motion reference pair."""
    init_scale_hypotheses: List[float] = field(default_factory=lambda: [0.7, 1.0, 1.5, 2.0, 3.0, 5.0, 8.0])
    """Multiples of the linear alignment's scale the window is solved from (the best is kept)."""
    init_absolute_scales: List[float] = field(default_factory=lambda: [0.05, 0.1, 0.2, 0.4, 0.8, 1.6])
    """Metres of the reference pair's baseline the window is also solved from."""
    init_solve_iterations: int = 30
    """Levenberg-Marquardt iterations of each window solve of the scale search (the chosen
    scale's window is then solved with 100). 10 against 30, full default runs on the tuning
    sequences 1e / 1m / 2e / 2m (benchmarks/results/vio_mapping_tracker.md): mean mesh F 0.756
    against 0.754, ATE 2.18 against 2.36 cm, the start's scale search about half the CPU
    (tracker alone, 1e 4.8 -> 2.6 s, 1m 8.1 -> 5.7 s); but on the shared handheld recording the
    start came at frame 392 (20.9 s) against 156 (6.8 s): solves stopped early read as failed
    beside the minimum (``init_failed_solve_ratio``), so the window slid on. Kept at 30."""
    init_parallel: bool = True
    """The start's window solves (one per scale) shared with a forked copy of the tracker's
    process, every other one there (:mod:`.forked`; Linux, in a process with one Python thread:
    the tracker's own process, ``pipeline.tracker_process``). The same solves, so the same start,
    9-31 % sooner while mapping waits for it (``benchmarks/results/tracker_stalls.md``, README)."""
    init_scale_min_rise: float = 0.5
    """The window error (chi^2 / 2) at half and at twice the chosen scale must exceed its
    minimum by this much (0.5: one sigma), else the window slides on: slow motion leaves the
    scale unobservable."""
    init_max_wait_s: float = 6.0
    """After this long of unobservable windows the best window solve is taken anyway (logged)."""
    init_failed_solve_ratio: float = 3.0
    """A window solve ending above this multiple of the lowest error counts as failed (a failed
    solve ends orders of magnitude above). 1.5 read a sharp scale minimum as failed solves
    beside it: the shared handheld recording started at frame 369 (19.5 s) with it and at
    frame 156 (6.8 s; 4.9 s with the frames the refinement poses) with 3.0; the tuning
    sequences s0-s2 are unchanged (their windows never come near either ratio)."""
    visual_start: bool = True
    """Until the visual-inertial start, a visual-only tracker on the same tracks poses the frames
    up to scale (``ok``, in its own frame), and once the start succeeds they are reported again
    in the metric frame (a similarity fitted on the start window's keyframes; taken back, not ok,
    when it cannot be fitted): the live trajectory begins about a second in instead of after
    ``init_min_span_s`` (:mod:`.visual_start`). Nothing it poses is mapped."""
    visual_start_window: int = 10
    """Keyframes of the visual start's sliding window."""
    visual_start_min_ray_angle_deg: float = 0.8
    """``min_ray_angle_deg`` of the visual start (the VIO's own is 1.2). Slow motion before the
    metric start gives little parallax: on the shared handheld recording (frames 278-289, rays
    0.3-0.6 degrees apart) the visual start at 1.2 triangulated no new landmark for 1 s, fell
    under ``min_tracked_landmarks`` and reported 12 frames not ok; at 0.8 none."""
    visual_start_max_residual: float = 0.1
    """The similarity's RMS position residual allowed, as a share of the start window's extent."""
    recover_start: bool = False
    """Once a moving start initialises, the frames of its window are posed and reported in
    ``TrackingResult.recovered`` (keyframes at their optimised poses, and mapped; the frames
    between them interpolated) instead of staying ``ok=False``: the map and the trajectory
    begin with the window's first keyframe, seconds before the start. Off by default, by
    measurement: the window's shape is right (Sim3 ATE 2 mm on the default sequence) but its
    scale is not yet (12 % small; the sliding window needs ~3.5 s more to reach 1 %), and
    mapping it lowered the default room's mesh F from 0.363 to 0.121 (ATE 3.9 -> 7.0 cm)."""
    recover_max_frames: int = 500
    """At most this many frames back are recovered (25 s at 20 Hz, the reach of a history
    refinement, ``refine_max_history_s``; the pipeline keeps the scorer's ground truth of as
    many frames). 200 left the frames 10-25 s back where they were when a later refinement
    moved their keyframes."""
    refine_after_s: List[float] = field(default_factory=lambda: [3.0, 6.0, 20.0, 40.0])
    """Seconds after the start at which the whole history of keyframes (the start window's
    included) is solved in one visual-inertial batch (:mod:`.history`: IMU factors, landmarks
    of every track, scale, gravity, biases and velocities all free) and the sliding window is
    re-seeded from it; the frames since the history's first keyframe are reported again in
    ``TrackingResult.recovered`` at the refined poses (:mod:`.refine`). Empty: never.
    [3.0] against [] (tuning seeds 0-2, 15 s, easy / medium; ATE se3 over the frames from the
    start on, the frames tracked without it): s0 3.9 / 2.9 -> 1.7 / 2.6 cm, s1 7.0 / 1.6 ->
    4.0 / 2.8 cm (medium worse), s2 1.7 / 1.5 -> 1.7 / 1.3 cm; frames posed 1313 -> 1693 of
    1800. Default sequence (``python -m smapkit``, the default run): frames not ok 82 -> 0,
    ATE 3.9 -> 2.0 cm, mesh F 0.362 -> 0.739. A second refinement at 10 s: s0 2.0 / 2.5,
    s1 4.0 / 2.8 cm over all frames (no better). A second one at 6 s (the default, [3.0, 6.0]
    against [3.0]; tuning sequences s0 easy, s1 easy / medium, s2 easy / medium, 15 s): ATE
    2.02 / 3.72 / 2.88 / 2.05 / 1.63 -> 1.59 / 3.73 / 2.52 / 1.94 / 1.23 cm, scale error
    +0.83 / -2.02 / +0.92 / +0.79 / -0.92 -> -0.07 / -2.22 / +0.10 / +0.25 / -0.28 %; the
    default room's mesh F 0.744 -> 0.736 (one run each: the keyframes fused before 6 s stay
    where they were fused). A third at 12 s on 30 s tuning sequences: ATE 3.09 -> 3.07 cm,
    |scale error| 0.60 -> 0.36 % (not kept: no better in ATE, a 15 s run never reaches it, and
    ``refine_map_start`` would wait for it); a fourth at 20 s: ATE 3.32 cm.
    [3.0, 6.0, 20.0, 40.0] with ``recover_max_frames=500`` against [3.0, 6.0] with 200 (the
    default before, the report's row ``refine_36``; ``python benchmarks/vio_tuning.py --rows
    default,refine_36 --sequences 1e,2e,3e,4e --variants blur+distortion``, tracker alone, 60 s,
    752x480 gray, ``benchmarks/results/vio_tuning.md``): ATE 2.70 / 3.68 / 2.31 / 1.74 against 3.16 / 3.67 /
    3.98 / 1.31 cm (mean 2.61 against 3.03), scale error 0.51 / 0.01 / 0.11 / 0.29 against 1.60 /
    0.38 / 0.51 / 0.27 % (mean 0.23 against 0.69), tracker CPU +23 % (the two more batches). A
    15 s run never reaches 20 s: full default runs on the 15 s tuning sequences 1e / 1m / 2e /
    2m (``recover_max_frames`` alone acts there) map at mesh F 0.748 / 0.768 / 0.715 / 0.791
    (mean 0.7555) against 0.747 / 0.766 / 0.715 / 0.791 (0.7546)."""
    refine_defer_map: bool = True
    """With ``refine_after_s``: keyframes made before the first refinement go to the map only
    then, at their refined poses (in the recovered results), so the map never holds the
    start's scale."""
    refine_early_depth: bool = True
    """With ``refine_defer_map``: the keyframes made before the first refinement go to the map
    at once, ``provisional`` (:class:`~smapkit.core.interfaces.KeyframeMap`): their depth is
    predicted from the start's poses while the core that would wait is free, and the pipeline
    fuses it when the refinement settles them, at the refined poses, the depth scaled with its
    window (the start's scale is a few per cent off: factors 0.91-0.99 on 1e / 2e). On against
    off, full default runs on the tuning sequences 1e / 1m / 2e / 2m / 3e / 3m / 4e / 4m: mean
    mesh F 0.7118 against 0.7100 (with the start's search as it was before, 0.7135 against
    0.7101; ``benchmarks/results/vio_mapping_start.md``). On the default sequence, campaign
    paused, two runs each: real-time factor 0.616 / 0.616 against 0.486 / 0.555, latency p95
    1.50 / 1.57 against 1.70 / 1.69 s, mesh F 0.795 / 0.796 against 0.803 / 0.806."""
    refine_defer_map_to_last: bool = False
    """With ``refine_defer_map``: defer to the last refinement of ``refine_after_s`` instead of
    the first, so that no keyframe is fused at a pose a later refinement moves (the second
    batch moved the keyframes mapped at the first by 2-5 cm as a block on the tuning sequence
    s2 easy, against 2-3 mm for the final poses of the rest). On against off (full runs, mesh F):
    tuning sequences s1 easy 0.658 / 0.745, s1 medium 0.764 / 0.762, s2 easy 0.741 / 0.718,
    s2 medium 0.790 / 0.792 (mean 0.738 / 0.754: worse, s1 easy's precision fell 0.845 -> 0.710),
    so off by default; on the default sequence (s0 easy) 0.800 against 0.736. Re-fusing every
    keyframe's depth at the final poses instead lowered s2 easy's F (0.613 -> 0.550 with 250
    features): the depth was computed at the old poses."""
    refine_map_start: bool = False
    """The second refinement of ``refine_after_s`` (the only one when it lists one) also maps
    the start window's keyframes, at its poses: the map then covers the seconds before the
    start. Not the first, whose poses of the window are 1-2 % off in local scale (mapping them
    there lowered the default room's mesh F 0.744 -> 0.690). On against off (full default runs,
    tuning sequences 1e / 1m / 2e / 2m, benchmarks/results/vio_mapping_start_at2.md): mesh F
    0.795 / 0.853 / 0.827 / 0.831 -> 0.797 / 0.877 / 0.847 / 0.828 (mean 0.827 -> 0.838, recall
    0.782 -> 0.810), 9-19 map keyframes more, about 10 % less real-time factor. Off all the same:
    on the default sequence F 0.834 (the README's run) -> 0.816 / 0.815 (two runs), the fused map's depth error
    0.034 -> 0.065 m, because the camera starts from rest and the start window's keyframes'
    depth is two to four times as wrong as the rest's (AbsDiff 0.06-0.17 m against 0.02-0.05 m);
    the held-out room 1001 lost too when this was last measured (0.580 -> 0.539). The default
    sequence decided it, so it is not untouched for this setting. Until the twenty-sixth
    session the option mapped them at the last refinement, 40 s after the start, which a 15 s
    run never reaches (benchmarks/results/vio_mapping_map_start.md)."""
    refine_min_history_s: float = 5.0
    """... and only once the history (start window included) spans this long: over 1.6-2 s of
    the tests' 3 s sequence the batch scaled the trajectory x2.6 / x1.4, the wrong way."""
    refine_max_scale_change: float = 1.5
    """A batch that changes the history's end-to-end distance by more than this factor (either
    way) is not applied (counted in ``refinement_rejected``)."""
    refine_max_later_scale_change: float = 1.1
    """... and once one batch has been applied, a later one beyond this factor is not applied
    either: the first batches observed the scale, later ones refine it. On the real handheld
    recording (``../shared/data/handheld_vi_room``, slow motion), without this guard, the 20 s
    batch moved the history x0.76 and the 40 s one wanted x1.57 (its live trajectory jumped at
    4 m/s); with it both are rejected. The second batch on the default sequence: x1.006."""
    refine_max_history_s: float = 25.0
    """The batch holds the keyframes of at most this long (the IMU buffer keeps 30 s)."""
    refine_min_views: int = 3
    """A track enters the batch as a landmark when this many keyframes see it."""
    refine_iterations: int = 50
    """Levenberg-Marquardt iterations of each batch solve."""
    refine_tolerance: float = 1e-6
    """Relative and absolute error tolerance at which each batch solve stops."""
    refine_scales: List[float] = field(default_factory=lambda: [1.0])
    """Multiples of the estimate's scale (about the first keyframe) the batch starts from; the
    lowest error is kept."""
    init_accel_bias_sigma: float = 0.1
    """Prior standard deviation of the accelerometer bias in the moving-start window, m/s^2."""
    init_scale_refinements: int = 5
    """Steps of a 1-D search from the best of those hypotheses (parabola in log scale, or the
    range doubled past an end)."""
    init_scale_tolerance: float = 0.01
    """The 1-D search stops when its next scale is within this (relative) of a tried one."""
    init_absolute_if_unbracketed: bool = True
    """Solve the window from ``init_absolute_scales`` only when the multiples of the linear
    scale do not bracket a minimum (their best between two that did not fail). With the 1 %
    stop above, against solving every hypothesis and a 0.1 % stop (tracker alone, 15 s,
    512x384, tuning sequences 1e / 1m / 2e / 2m / 3e / 3m / 4e / 4m): the start's search 4.9 /
    12.1 / 3.2 / 1.1 / 2.9 / 5.2 / 1.7 / 4.0 -> 1.9 / 5.2 / 1.9 / 1.3 / 1.2 / 5.4 / 0.7 / 1.2 s
    per attempt (35.1 -> 18.8 s: while it runs nothing else of the run can, no keyframe exists yet), ATE
    3.73 / 2.52 / 1.94 / 1.23 / 8.64 / 0.92 / 1.28 / 2.55 -> 3.41 / 1.80 / 2.05 / 1.23 / 7.50 /
    0.93 / 1.23 / 2.25 cm (mean 2.85 -> 2.55), same start frames; full default runs mean mesh F
    0.7101 -> 0.7100 (1e 0.746 -> 0.706 in two runs, 4m 0.628 -> 0.689;
    ``benchmarks/results/vio_mapping_start.md``). The shared handheld recording starts at frame
    156 with either (its windows do not bracket: the absolute scales are solved)."""
    gravity_tolerance: float = 0.15
    """Relative |g| error allowed in the unconstrained alignment."""
    static_window_s: float = 0.5
    """A static start needs this long at rest."""
    static_gyro_std: float = 0.05
    static_accel_std: float = 1.0
    static_flow_px: float = 1.0
    """Median image motion per frame below which the image counts as still ..."""
    static_drift_px: float = 3.0
    """... while its tracks also move less than this (median) over every ``static_window_s``.
    Vibration at rest moves them up to 1.1 px in 0.5 s on EuRoC V1_01's start; a camera creeping
    at 0.8 px a frame, 8 px."""
    # failure bounds
    min_tracked_landmarks: int = 10
    """Fewer landmarks tracked in a frame: it is reported ok=False (IMU only)."""
    max_visual_loss_s: float = 2.0
    """Re-initialise after this long without enough landmarks."""
    warm_restart: bool = True
    """After a GTSAM failure while tracking (a nearly indeterminate system), restart the window
    from the last keyframe's state carried to the frame by the IMU (the map's frame and scale
    kept, tracking goes on at once) instead of a new start from structure from motion. (After
    a visual loss the carried state has run on the IMU alone for ``max_visual_loss_s``, so that
    re-initialises: tried on the shared handheld recording, a warm restart there carried on from
    a window whose new landmarks reprojected 6-40 px off and was lost again.)"""
    warm_restart_velocity_sigma: float = 0.1
    """m/s: the restarted window's velocity prior (the carried velocity's uncertainty)."""
    max_speed_mps: float = 6.0
    max_gyro_bias: float = 0.3
    max_accel_bias: float = 1.5
    max_imu_gap_s: float = 0.25
    """A longer IMU hole inside a keyframe interval resets the estimate."""
    max_frame_gap_s: float = 0.6
    """A longer gap between frames resets the estimate."""
    vo_scene_depth: float = 2.0
    """gtsam_vo: the up-to-scale map is scaled so its first median depth is this."""


@dataclass
class GtsamVoConfig(GtsamVioConfig):
    """Monocular GTSAM visual odometry (up to scale; scored with Sim3)."""

    inertial: bool = False
    frontend: FrontendConfig = field(default_factory=lambda: FrontendConfig(klt_levels=4))
    """No gyro to predict the image motion from: KLT starts each track where it was, so it needs
    a deeper pyramid (4 levels: ~100 px a frame). Chosen on synthetic 10 fps difficult sequences
    of the tuning seeds 0-2 (ATE 0.043 / 0.103 / 0.132 m against 0.060 / 0.109 / 0.213 with 3) and
    the real handheld recording (850 of 850 frames tracked after initialisation against 792 of
    846). gtsam_vio keeps 3: there it delayed the handheld start from frame 254 to 372."""
    init_keyframes: int = 10
    init_min_span_s: float = 1.0
    """No scale to observe: a 1 s window of 10 keyframes starts it."""
