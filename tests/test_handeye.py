import json

import numpy as np
import pytest

from surgvision.errors import CalibrationError, InputError
from surgvision.geometry.board import Board
from surgvision.geometry.handeye import calibrate_from_images, calibrate_hand_eye, read_poses
from surgvision.geometry.poses import invert, matrix_from_xyzabc, rotation_angle
from surgvision.sim.boards import simulate_calibration
from surgvision.sim.scene import Rig


def _errors(est, true):
    return (np.linalg.norm(est[:3, 3] - true[:3, 3]),
            np.degrees(rotation_angle(est[:3, :3].T @ true[:3, :3])))


@pytest.mark.parametrize("board", [Board("chessboard", 9, 6, 25.0), Board("charuco", 8, 6, 30.0, 22.0)],
                         ids=["chessboard", "charuco"])
def test_recovers_hand_eye_from_rendered_boards(tmp_path, board):
    truth = simulate_calibration(tmp_path, board, n_views=12, seed=3)
    images = sorted((tmp_path / "images").glob("*.png"))
    res, skipped = calibrate_from_images(images, read_poses(tmp_path / "poses.json"), board, Rig.default().camera)
    assert skipped.count(None) >= 10
    dt, dr = _errors(res.cam2ee, np.array(truth["cam2ee"]))
    assert dt < 1.0 and dr < 0.2, (dt, dr)
    assert res.residual_mm < 1.0
    # the paper's X is ee2cam: its inverse is what OpenCV returns
    np.testing.assert_allclose(res.ee2cam @ res.cam2ee, np.eye(4), atol=1e-9)


def _synthetic_motions(rng, n=10):
    X_inv = matrix_from_xyzabc([30, -20, 80, 0.2, -0.1, 1.4])  # cam2ee
    board2base = matrix_from_xyzabc([500, 50, 0, 0.3, 0, np.pi])
    ee2base, board2cam = [], []
    for _ in range(n):
        T = matrix_from_xyzabc(np.r_[rng.uniform(-100, 100, 3) + [500, 0, 600], rng.uniform(-0.5, 0.5, 3) + [np.pi, 0, np.pi]])
        ee2base.append(T)
        board2cam.append(invert(T @ X_inv) @ board2base)
    return X_inv, ee2base, board2cam


@pytest.mark.parametrize("method", ["PARK", "TSAI", "HORAUD", "ANDREFF", "DANIILIDIS"])
def test_all_methods_exact_on_noise_free_motions(rng, method):
    X_inv, A, B = _synthetic_motions(rng)
    res = calibrate_hand_eye(A, B, method)
    dt, dr = _errors(res.cam2ee, X_inv)
    assert dt < 1e-3 and dr < 1e-3
    assert res.residual_mm < 1e-3


def test_bad_calibration_input(rng):
    X_inv, A, B = _synthetic_motions(rng, 4)
    with pytest.raises(InputError, match="unknown hand-eye method"):
        calibrate_hand_eye(A, B, "MAGIC")
    with pytest.raises(CalibrationError, match="at least 3"):
        calibrate_hand_eye(A[:2], B[:2])
    bad = A[0].copy()
    bad[:3, :3] *= 1.01
    with pytest.raises(InputError, match=r"ee2base\[0\].*not a rotation"):
        calibrate_hand_eye([bad] + A[1:], B)


def test_read_poses_formats(tmp_path):
    (tmp_path / "p.json").write_text(json.dumps({"poses": [[500, 0, 650, -np.pi, 0, np.pi]]}))
    T = read_poses(tmp_path / "p.json")[0]
    np.testing.assert_allclose(T[:3, :3], np.diag([-1, 1, -1]), atol=1e-12)
    np.save(tmp_path / "p.npy", np.zeros((2, 5)))
    with pytest.raises(InputError, match="N x 6"):
        read_poses(tmp_path / "p.npy")
    (tmp_path / "t.json").write_text('{"poses": [[1, 2')
    with pytest.raises(InputError, match="truncated"):
        read_poses(tmp_path / "t.json")
