# mvs=spa_checked: SPA-MVSNet (weights/spa.pt) with the photometric check of its depth, beyond
# the paper: a plane sweep in a +-20 % band around the network's depth refines each pixel and
# keeps those the sweep's filters confirm (planesweep's ZNCC, peak-ratio and two-view checks),
# coarse to fine: 8 planes over the band, then 5 over one coarse step either side of each
# pixel's winner (13 planes; 24 uniform ones before).
# The band and the planes were chosen on the validation seeds 500 and 501 only
# (benchmarks/results/knobs_check.md: mean mesh F 0.800 against 0.782 with 24 planes;
# MVS 521 against 644 ms per keyframe on the default room, knobs_check_room0.md, one run each;
# benchmarks/results/tables_mvs.md reports the check on held-out seeds and the HoloLens frames).
# The check's small holes (textureless walls and floors) are filled from the confirmed depth
# around them, within 8 px at 256x192, where it agrees with the network's depth within 5 %
# (refine_fill_px, refine_fill_from: chosen on the VIO's tuning sequences 1e / 1m / 2e / 2m,
# benchmarks/results/vio_mapping_filli.md: mean mesh F 0.776 -> 0.823, higher on all four;
# filling from the network's own depth gave 0.783, vio_mapping_fillr.md). Since the
# twenty-third session a fill needs the confirmed depth around it to be one surface: its
# Gaussian-weighted relative standard deviation at most 10 % (refine_fill_max_spread; the
# rule, fixed before the real frames were run: the gate with the highest tuning F unless it
# loses more than 0.003; vio_mapping_fillgate.md: 0.824 against 0.823, 5 % 0.822, a least
# confirmed share of 0.3 / 0.5 0.791 / 0.780).
defaults:
  - spa
  - _self_
refine: sweep
sweep:
  num_planes: 8
  refine_planes: 5
refine_fill_px: 8
refine_fill_from: confirmed
refine_fill_max_spread: 0.1
