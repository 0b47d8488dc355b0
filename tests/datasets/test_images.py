"""Camera images: undistortion."""
from smapkit.datasets.images import Undistorter


def test_undistorter_keeps_K_and_maps_inside_for_barrel_distortion():
    from smapkit.core.types import PinholeCamera

    cam = PinholeCamera(752, 480, 458.654, 457.296, 367.215, 248.375,
                        (-0.28340811, 0.07395907, 0.00019359, 1.76187114e-05))
    und = Undistorter(cam)
    assert und.camera.K.tolist() == cam.K.tolist() and und.camera.distortion == ()
    assert (und.map_x >= 0).all() and (und.map_x <= 751).all()
    assert (und.map_y >= 0).all() and (und.map_y <= 479).all()
    assert abs(und.map_x[240, 376] - 376) < 1.0            # centre barely moves
    assert abs(und.map_x[240, 0] - 0) > 20                  # edges move inwards
