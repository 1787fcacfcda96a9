"""The batched Kalman filter against an independent oracle (filterpy), track by track."""

import numpy as np
from filterpy.kalman import KalmanFilter

from conductor.tracking import kalman
from conductor.tracking.config import TrackerConfig


def _random_states(rng, n):
    x = np.column_stack(
        [
            rng.uniform(-50, 50, (n, 3)),  # x, y, z
            rng.uniform(-1.0, 1.0, n),  # yaw, away from the ±π seam
            rng.uniform(1.0, 6.0, (n, 3)),  # l, w, h
            rng.uniform(-15, 15, (n, 3)),  # vx, vy, vz
        ]
    )
    a = rng.normal(size=(n, kalman.DIM_X, kalman.DIM_X))
    p = a @ a.transpose(0, 2, 1) + 0.1 * np.eye(kalman.DIM_X)  # symmetric positive definite
    return x, p


def test_predict_and_update_match_filterpy_on_random_tracks():
    rng = np.random.default_rng(7)
    cfg = TrackerConfig()
    n, dt = 32, 0.13
    x, p = _random_states(rng, n)
    z = kalman.measurement(
        np.column_stack(
            [
                x[:, :3] + rng.normal(0, 0.5, (n, 3)),
                x[:, 4:7] + rng.normal(0, 0.2, (n, 3)),
                x[:, 3] + rng.uniform(-0.3, 0.3, n),  # no orientation flip, no wrap
            ]
        )
    )
    xp, pp = kalman.predict(x.copy(), p.copy(), dt, cfg)
    xu, pu = kalman.update(xp.copy(), pp.copy(), z, cfg)
    for i in range(n):
        kf = KalmanFilter(dim_x=kalman.DIM_X, dim_z=7)
        kf.x, kf.P = x[i].copy(), p[i].copy()
        kf.F, kf.Q = kalman.transition(dt), kalman.process_noise(dt, cfg)
        kf.H, kf.R = kalman.H, kalman.measurement_noise(cfg)
        kf.predict()
        np.testing.assert_allclose(xp[i], kf.x, rtol=1e-9, atol=1e-9)
        np.testing.assert_allclose(pp[i], kf.P, rtol=1e-9, atol=1e-9)
        kf.update(z[i])
        np.testing.assert_allclose(xu[i], kf.x, rtol=1e-7, atol=1e-8)
        np.testing.assert_allclose(pu[i], kf.P, rtol=1e-7, atol=1e-8)


def test_a_heading_measured_backwards_is_flipped_before_the_update():
    cfg = TrackerConfig()
    x, p = _random_states(np.random.default_rng(1), 1)
    x[0, 3] = 0.2
    z = kalman.measurement(np.array([[*x[0, :3], *x[0, 4:7], 0.2 + np.pi]]))
    xu, _ = kalman.update(x.copy(), p.copy(), z, cfg)
    same = kalman.measurement(np.array([[*x[0, :3], *x[0, 4:7], 0.2]]))
    xs, _ = kalman.update(x.copy(), p.copy(), same, cfg)
    np.testing.assert_allclose(xu, xs, atol=1e-9)  # a box seen back-to-front is the same box
