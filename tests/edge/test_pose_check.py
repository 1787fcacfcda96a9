"""Pose forgery: a CAV's claimed pose is checked against the RSU's map of the same
objects (hand-built PSMs of one scene seen from two poses)."""

import numpy as np
import pytest

from conductor.core.contracts import AgentKind, FeatureMessage
from conductor.core.errors import ConfigError
from conductor.core.geometry import pose_matrix
from conductor.edge.admission import Admission, AdmissionConfig, Admitted
from conductor.edge.pose_check import (
    PoseCheckConfig,
    PoseVerdict,
    check_pose,
    objects_in,
)
from conductor.perception import codec
from conductor.perception.grid import BevGrid

GRID = BevGrid(half_extent=32.0, voxel=0.8)


def _scatter(n, rng, half=22.0, gap=5.0):
    """``n`` points in a square, at least ``gap`` apart (an irregular scene)."""
    out: list[np.ndarray] = []
    while len(out) < n:
        p = rng.uniform(-half, half, 2)
        if all(np.hypot(*(p - q)) >= gap for q in out):
            out.append(p)
    return np.array(out)


def _render(points, pose, grid=GRID):
    """(H, W) uint8 PSM of the grid at ``pose`` with a 3 × 3 blob at each locale point."""
    n = grid.out_size
    psm = np.zeros((n, n), np.uint8)
    inv = np.linalg.inv(pose)
    for x, y in points:
        lx, ly = (inv @ np.array([x, y, 0.0, 1.0]))[:2]
        col = int((lx + grid.half_extent) // grid.out_cell)
        row = int((ly + grid.half_extent) // grid.out_cell)
        if 1 <= row < n - 1 and 1 <= col < n - 1:
            psm[row - 1 : row + 2, col - 1 : col + 2] = np.maximum(
                psm[row - 1 : row + 2, col - 1 : col + 2], 110
            )
            psm[row, col] = 230
    return psm


@pytest.fixture
def world():
    rng = np.random.default_rng(3)
    shared = _scatter(10, rng, half=18.0)  # both see these
    rsu_only = np.array([[-26, 27], [-13, 28.5], [-2, 26], [9, 29], [17, 27.5], [27, 25.0]])
    cav_only = np.array([[-20.0, -25.0], [18.0, -27.0]])  # hidden from the RSU
    rsu_pose = pose_matrix(0.0, 0.0, 5.0, 0.0)
    cav_pose = pose_matrix(3.0, -2.0, 1.8, np.radians(30.0))
    rsu = objects_in(_render(np.vstack([shared, rsu_only]), rsu_pose), rsu_pose, GRID, 0.3)
    cav_psm = _render(np.vstack([shared, cav_only]), cav_pose)
    return rsu, cav_psm, cav_pose, shared


def test_objects_are_found_where_the_scene_has_them(world):
    rsu, _, _, shared = world
    d = np.linalg.norm(shared[:, None] - rsu[None], axis=-1).min(axis=1)
    assert len(rsu) == 16 and d.max() < GRID.out_cell  # sub-cell: within a cell


def test_an_honest_pose_is_consistent(world):
    rsu, psm, pose, _ = world
    r = check_pose(rsu, objects_in(psm, pose, GRID, 0.3), PoseCheckConfig(), pose[:2, 3])
    assert r.verdict is PoseVerdict.CONSISTENT and r.claimed_matches >= 9


def test_a_pose_within_the_tolerance_is_consistent(world):
    rsu, psm, pose, _ = world
    lied = pose.copy()
    lied[:2, 3] += (0.7, -0.5)  # localization-grade error
    r = check_pose(rsu, objects_in(psm, lied, GRID, 0.3), PoseCheckConfig(), lied[:2, 3])
    assert r.verdict is PoseVerdict.CONSISTENT


@pytest.mark.parametrize("shift", [(5.0, 0.0), (-3.0, 4.0), (0.0, -9.0)])
def test_a_shifted_pose_is_caught_and_its_shift_found(world, shift):
    rsu, psm, pose, _ = world
    lied = pose.copy()
    lied[:2, 3] += shift
    r = check_pose(rsu, objects_in(psm, lied, GRID, 0.3), PoseCheckConfig(), lied[:2, 3])
    assert r.verdict is PoseVerdict.INCONSISTENT
    assert np.hypot(*(np.array(r.best_shift_m) + shift)) < 1.0
    assert r.best_matches >= 9 and r.claimed_matches < r.best_matches / 2


def test_a_turned_pose_is_caught_only_with_the_turn_search(world):
    rsu, psm, pose, _ = world
    lied = pose @ pose_matrix(0.0, 0.0, 0.0, np.radians(8.0))
    objects = objects_in(psm, lied, GRID, 0.3)
    r = check_pose(rsu, objects, PoseCheckConfig(), lied[:2, 3])
    assert r.verdict is PoseVerdict.INCONSISTENT and r.best_turn_deg == pytest.approx(-8.0)
    blind = check_pose(rsu, objects, PoseCheckConfig(yaw_search_deg=()), lied[:2, 3])
    assert blind.verdict is not PoseVerdict.INCONSISTENT


def test_a_cav_that_shares_too_little_is_unverifiable(world):
    rsu, _, pose, shared = world
    psm = _render(shared[:2], pose)
    lied = pose.copy()
    lied[:2, 3] += (6.0, 0.0)
    r = check_pose(rsu, objects_in(psm, lied, GRID, 0.3), PoseCheckConfig(), lied[:2, 3])
    assert r.verdict is PoseVerdict.UNVERIFIABLE
    empty = check_pose(rsu, np.zeros((0, 2)))
    assert empty.verdict is PoseVerdict.UNVERIFIABLE


def _admitted(rsu_psm, rsu_pose, cavs):
    def decoded(psm):
        return codec.Decoded(np.zeros(0, np.int64), np.zeros((0, 4), np.float32), psm[None])

    msgs = [FeatureMessage(0, AgentKind.RSU, 1.0, rsu_pose, b"")]
    decs = [decoded(rsu_psm)]
    for i, (psm, pose) in enumerate(cavs):
        msgs.append(FeatureMessage(1000 + i, AgentKind.CAV, 1.0, pose, b""))
        decs.append(decoded(psm))
    return Admitted(msgs, decs)


def test_admission_leaves_a_forger_out_of_fusion_and_counts_it(world):
    _, psm, pose, shared = world
    rsu_pose = pose_matrix(0.0, 0.0, 5.0, 0.0)
    rsu_psm = _render(shared, rsu_pose)
    lied = pose.copy()
    lied[:2, 3] += (0.0, 7.0)
    admitted = _admitted(rsu_psm, rsu_pose, [(psm, pose), (psm, lied), (psm[:0], pose)])
    admitted.decoded[3] = admitted.decoded[1]  # a third CAV, honest too
    on = Admission(AdmissionConfig(pose_check=PoseCheckConfig()))
    assert on.verify_poses(admitted, [0, 1, 2, 3], GRID) == [0, 1, 3]
    assert on.rejected["pose_inconsistent"] == 1
    assert on.pose_checks[1001].verdict is PoseVerdict.INCONSISTENT
    assert on.verify_poses(admitted, [0, 3], GRID) == [0, 3]  # only the chosen are checked
    assert set(on.pose_checks) == {1002} and on.rejected["pose_inconsistent"] == 1
    off = Admission(AdmissionConfig())
    assert off.verify_poses(admitted, [0, 1, 2, 3], GRID) == [0, 1, 2, 3]
    assert not off.rejected


@pytest.mark.parametrize(
    "field,value",
    [("confident", 0.0), ("share", 1.5), ("search_m", -1.0), ("tolerance_m", 20.0),
     ("min_matches", 0), ("yaw_search_deg", (90.0,))],
)  # fmt: skip
def test_bad_pose_check_settings_are_refused(field, value):
    with pytest.raises(ConfigError):
        PoseCheckConfig(**{field: value})
