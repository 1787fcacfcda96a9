import numpy as np

from conductor.perception.nms import greedy_nms_reference, rotated_nms


def test_hand_made_boxes():
    boxes = np.array(
        [
            [0, 0, 0, 4, 2, 1, 0.0],
            [0.2, 0, 0, 4, 2, 1, 0.05],  # duplicate of 0
            [10, 0, 0, 4, 2, 1, 0.0],
            [10.1, 0.1, 0, 4, 2, 1, np.pi],  # duplicate of 2, facing the other way
            [0, 3, 0, 4, 2, 1, 0.0],  # next lane over
        ],
        np.float32,
    )
    scores = np.array([0.9, 0.95, 0.5, 0.6, 0.7], np.float32)
    keep = rotated_nms(boxes, scores, 0.15)
    assert keep.tolist() == [1, 4, 3]


def test_matches_greedy_reference():
    rng = np.random.default_rng(3)
    for _ in range(5):
        n = 60
        boxes = np.column_stack(
            [
                rng.uniform(0, 20, (n, 2)),
                np.zeros(n),
                rng.uniform(3, 6, n),
                rng.uniform(1.5, 2.5, n),
                np.ones(n),
                rng.uniform(-np.pi, np.pi, n),
            ]
        ).astype(np.float32)
        scores = rng.uniform(size=n).astype(np.float32)
        assert (
            rotated_nms(boxes, scores, 0.15).tolist()
            == greedy_nms_reference(boxes, scores, 0.15).tolist()
        )


def test_empty():
    assert rotated_nms(np.zeros((0, 7), np.float32), np.zeros(0, np.float32), 0.1).size == 0
