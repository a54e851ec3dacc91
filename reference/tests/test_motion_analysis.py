import numpy as np

from ctadepth_ref.motion_analysis import FRAME_RATE, motion_class, static_inverse_depth

K = [60.0, 60.0, 16.0, 8.0]


def _pose(tx=0.0, ty=0.0, tz=-1.0, yaw=0.0):
    """reference->neighbour transform of a camera that moved forward by -tz (points come closer)."""
    c, s = np.cos(yaw), np.sin(yaw)
    T = np.eye(4)
    T[:3, :3] = [[c, 0, s], [0, 1, 0], [-s, 0, c]]
    T[:3, 3] = [tx, ty, tz]
    return T


def test_static_points_triangulate_to_their_depth():
    rng = np.random.default_rng(0)
    depth = rng.uniform(2.0, 40.0, (16, 32))
    vel = np.zeros((16, 32, 3))
    T = [_pose(tx=0.05, tz=1.0, yaw=0.01), _pose(tx=-0.05, tz=-1.0, yaw=-0.01)]
    rho = static_inverse_depth(K, depth, vel, T, [-1, 1])
    np.testing.assert_allclose(rho, 1.0 / depth, rtol=1e-6)


def test_a_car_moving_with_the_camera_looks_infinitely_far():
    # The camera moves forward 1 m per frame; a car ahead moves with it at the same speed: it
    # does not move in the image, exactly like a point at infinity (clamped to 80 m).
    depth = np.full((16, 32), 10.0)
    vel = np.zeros((16, 32, 3))
    vel[..., 2] = 1.0 * FRAME_RATE
    T = [_pose(tz=1.0), _pose(tz=-1.0)]  # offsets -1, +1
    rho = static_inverse_depth(K, depth, vel, T, [-1, 1])
    off_centre = np.ones((16, 32), bool)
    off_centre[8, 16] = False  # the principal point has no parallax under forward motion
    assert np.isnan(rho[8, 16])
    np.testing.assert_allclose(rho[off_centre], 1.0 / 80.0)
    # A car coming towards the camera looks nearer than it is.
    vel[..., 2] = -0.5 * FRAME_RATE
    rho = static_inverse_depth(K, depth, vel, T, [-1, 1])
    assert (rho[off_centre] > 1.0 / 10.0).all()


def test_motion_classes():
    vel = np.zeros((1, 4, 3))
    vel[0, 1] = [0, 0, 5.0]
    vel[0, 2] = [0, 0, -5.0]
    vel[0, 3] = [3.0, 0, 0.5]
    assert motion_class(vel).tolist() == [[0, 1, 2, 3]]
