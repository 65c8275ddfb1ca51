"""The contact sheet shows, per view, the photo, the depth and the confidence it is given, labelled as asked."""
import numpy as np

from mvsmamba.visualization.photos import contact_sheet


def rows(confidence: np.ndarray):
    photo = np.random.default_rng(0).random((48, 64, 3))
    depth = np.linspace(1.0, 2.0, 48 * 64).reshape(48, 64)
    return [("view", photo, depth, confidence, (1.0, 2.0))]


def test_the_confidence_column_is_the_map_it_is_given():
    low, high = np.full((48, 64), 0.1), np.full((48, 64), 0.9)
    a, b = contact_sheet(rows(low), "m", width=64), contact_sheet(rows(high), "m", width=64)
    assert a.shape == b.shape and a.dtype == np.uint8
    differs = np.any(a != b, axis=(0, 2))  # columns that change with the confidence: the third tile only
    assert differs.any() and np.nonzero(differs)[0].min() > 2 * 64
    labelled = contact_sheet(rows(low), "m", width=64, confidence_label="ranking confidence")
    assert labelled.shape[0] == a.shape[0] and np.any(labelled != a)  # another title over the same tile
