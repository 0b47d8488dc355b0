# @package _global_
# Live use on a recording: frames arrive at the camera's rate (pipeline.playback_rate=1), and
# when mapping falls behind, the oldest queued keyframe is dropped (pipeline.backlog=drop_oldest); the
# queues hold 4 keyframes (the default's 1 would drop more: measured with 4).
# metrics.json: backlog.dropped_keyframes, playback (lag behind the camera), latency.
# python -m smapkit +experiment=live
pipeline:
  playback_rate: 1.0
  backlog: drop_oldest
  queue_size: 4
