"""The one-pass coverage masks (qg_dist/render/channels.py) against the channel-by-channel numpy reference."""

import numpy as np
import pytest

from qg_dist.render.channels import coverage_masks, coverage_masks_reference


@pytest.mark.parametrize("shape", [(54, 96, 32), (7, 5, 1), (24, 32, 3), (1, 1, 2)])
def test_coverage_masks_equal_the_reference(shape):
    h, w, n = shape
    rng = np.random.default_rng(h * w + n)
    alpha = rng.uniform(0, 1, (h, w)).astype(np.float32)
    alpha[rng.uniform(size=(h, w)) < 0.1] = 0.0  # nothing drawn there: no mask, whatever the channel
    feat = (rng.uniform(0, 1, (h, w, n)) * alpha[..., None] * (rng.uniform(size=(h, w, n)) < 0.5)).astype(np.float32)
    edge = 0.5 * alpha - np.float32(1e-7)  # exactly on the threshold, and one float below it
    feat[..., 0] = edge
    feat[: h // 2, :, n - 1] = np.nextafter(edge[: h // 2], np.float32(-1))
    want = coverage_masks_reference(feat, alpha, n)
    got = coverage_masks(feat, alpha, n)
    assert got.dtype == bool and got.shape == (n, h, w)
    np.testing.assert_array_equal(got, want)
    if n > 1 and h > 1:  # both sides of the threshold occur: the comparison is tested, not just all-False
        assert want[0][edge > 0].all() and not want[n - 1][: h // 2].any()


def test_coverage_masks_other_dtypes_and_nothing_drawn():
    rng = np.random.default_rng(1)
    alpha = rng.uniform(0, 1, (6, 8))
    feat = rng.uniform(0, 1, (6, 8, 2)) * alpha[..., None]
    np.testing.assert_array_equal(coverage_masks(feat, alpha, 2), coverage_masks_reference(feat, alpha, 2))
    assert not coverage_masks(None, alpha.astype(np.float32), 3).any()
    assert coverage_masks(None, alpha.astype(np.float32), 3).shape == (3, 6, 8)
