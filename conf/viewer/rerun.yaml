# Live 3D view with rerun (pip install 'smapkit[viewer]'). Headless it writes recording.rrd
# into the run folder (`rerun recording.rrd` opens it); viewer.spawn=true opens a window,
# viewer.connect=rerun+http://HOST:9876/proxy streams to a running viewer.
name: rerun
save: true
spawn: false
image_every: 5
