"""`research/feature_probe.py`: the ridge fit on a closed-form case, and the probe's crop, fit and PnP path with
oracle features (the true keypoints themselves, which a linear map reads exactly). Its `--smoke-test` run is in
`test_smoke.py`."""

import feature_probe as fp
import numpy as np
import pytest
import torch

from talon.config.schema import load_config
from talon.data.formats import read_dataset
from talon.model.losses import token_prior


def test_ridge_recovers_an_affine_map_and_shrinks_towards_the_mean_as_the_penalty_grows():
    rng = np.random.default_rng(0)
    x = rng.normal(size=(40, 300))  # more features than samples, as the probe's tokens
    w, b = rng.normal(size=(300, 3)), np.array([1.0, -2.0, 0.5])
    y = x @ w + b
    # A sample of the training set is fitted exactly as the penalty vanishes (the dual solution interpolates).
    (fit,) = fp.ridge(x, y, [x[:5]], scale=1e-10)
    np.testing.assert_allclose(fit, y[:5], atol=1e-6)
    # A huge penalty leaves only the mean of the targets.
    (flat,) = fp.ridge(x, y, [rng.normal(size=(4, 300))], scale=1e8)
    np.testing.assert_allclose(flat, np.broadcast_to(y.mean(0), (4, 3)), atol=1e-4)


@pytest.fixture(scope="module")
def tiny_splits(tiny_dataset):
    cfg = load_config("tiny_cpu")
    splits = {s: fp.load_split(read_dataset(tiny_dataset, "spades", s), cfg.data.image_size, cfg.data.crop_margin)
              for s in fp.SPLITS}
    assert all(len(splits[s].targets) > 0 for s in fp.SPLITS)
    return splits, read_dataset(tiny_dataset, "spades", "train").keypoints.points, cfg.data.image_size


def test_oracle_tokens_read_by_the_ridge_probe_give_the_true_keypoints_and_poses(tiny_splits):
    """Tokens that hold the true keypoints themselves: a linear map reads them exactly, so on the frames it was
    fitted to (the tiny data's few attitudes span too little for other frames) the probe's keypoints are the
    labels and PnP recovers the labelled poses."""
    splits, points, size = tiny_splits
    fitted = dict.fromkeys(fp.SPLITS, splits["train"])
    train = splits["train"].targets
    tokens = dict.fromkeys(fp.SPLITS, train.reshape(len(train), 1, -1))  # (N, 1, 2K)
    pred = fp.ridge_probe(tokens, fitted, size)
    assert fp.keypoint_error_px(pred["test"], splits["train"].targets, size) < 0.1  # the least penalty shrinks a little
    e_r, e_p = fp.pose_figures(pred["test"], splits["train"], points)
    assert e_r < 0.5 and e_p < 0.02


def test_oracle_tokens_read_by_the_heatmap_probe_land_near_the_true_keypoints(tiny_splits):
    """Each patch token holds, per keypoint, the log of a one-patch Gaussian around it: a diagonal linear map
    turns them into that Gaussian's heatmap, whose expected patch centre is the keypoint (pulled inwards where
    the grid truncates it). The probe must find that map, far below the train-mean predictor."""
    splits, points, size = tiny_splits
    grid = (size // 16, size // 16)
    tokens = {s: token_prior(torch.from_numpy(splits[s].targets).float(), grid, 2.0 / grid[1]).transpose(1, 2)
              .numpy() for s in fp.SPLITS}  # (N, P, K)
    pred = fp.heatmap_probe(tokens, grid, splits, size, steps=2000)
    mean = splits["train"].targets.mean(0)
    floor = fp.keypoint_error_px(np.broadcast_to(mean, splits["test"].targets.shape), splits["test"].targets, size)
    error = fp.keypoint_error_px(pred["test"], splits["test"].targets, size)
    assert error < 0.1 * floor, (error, floor)
    assert fp.pose_figures(pred["test"], splits["test"], points)[0] < 10.0


def test_the_camera_side_is_the_camera_centre_in_the_body_frame():
    """The camera centre in the body frame is `-R^T t`: unturned with the craft 10 m ahead on the optical axis, it
    is at -z; turned 90 deg about z with the craft 10 m along camera x, at +y."""
    split = fp.Split(crops=np.zeros((2, 1, 1, 3), np.uint8), targets=np.zeros((2, 1, 2)), transforms=[], cameras=[],
                     q=np.array([[0.0, 0.0, 0.0, 1.0], [0.0, 0.0, np.sin(np.pi / 4), np.cos(np.pi / 4)]]),
                     t=np.array([[0.0, 0.0, 10.0], [10.0, 0.0, 0.0]]))
    np.testing.assert_allclose(fp.camera_sides(split), [[0.0, 0.0, -1.0], [0.0, 1.0, 0.0]], atol=1e-12)


def test_side_accuracy_counts_only_frames_clear_of_each_axis():
    true = np.array([[0.9, 0.1, -0.5], [-0.8, 0.2, 0.5], [0.5, -0.25, 0.6]])
    pred = np.array([[1.0, -1.0, -1.0], [1.0, -1.0, 1.0], [1.0, 1.0, -1.0]])
    # x: 2 of 3 right; y: no frame beyond 0.3; z: 2 of 3 right
    np.testing.assert_allclose(fp.side_accuracy(pred, true), [2 / 3, np.nan, 2 / 3])


def test_turn_share_counts_the_frames_nearer_the_true_side_than_the_turned_one():
    """A half turn about z maps v = (1, 0, 0) to (-1, 0, 0): a prediction (0.2, 0, 0) is nearer the truth,
    (-0.2, 0, 0) the turn; v = (0, 0, 1) is on the turn's axis, the same both ways, and is left out."""
    half_z = np.diag([-1.0, -1.0, 1.0])
    true = np.array([[1.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]])
    pred = np.array([[0.2, 0.0, 0.0], [-0.2, 0.0, 0.0], [0.1, 0.9, 0.0], [0.0, 0.0, -1.0]])
    assert fp.turn_share(pred, true, half_z) == 2 / 3


def test_oracle_tokens_read_by_the_side_probe_tell_every_side_and_the_turn(tiny_splits):
    """Tokens that hold the camera's direction in the body frame: the ridge map reads its signs exactly, and
    tells every frame from its half turn about z."""
    splits, _, _ = tiny_splits
    tokens = {s: fp.camera_sides(splits[s])[:, None] for s in fp.SPLITS}  # (N, 1, 3)
    accuracy, share = fp.side_probe(tokens, splits, np.diag([-1.0, -1.0, 1.0]))
    np.testing.assert_array_equal(accuracy[np.isfinite(accuracy)], 1.0)
    assert np.isfinite(accuracy).any() and share == 1.0
