"""Which sources see a reference pixel: the geometry the view checks and the confidence head share."""
import torch

from mvsmamba.evaluation.view_reliability import seen_by_sources
from mvsmamba.utils.cameras import sources_seeing

K = torch.tensor([[40.0, 0, 32], [0, 40.0, 32], [0, 0, 1]])


def shifted(x: float) -> torch.Tensor:
    E = torch.eye(4)
    E[0, 3] = x
    return E


def test_a_source_to_the_side_sees_the_columns_its_image_still_holds():
    # at depth 4 a source 1 to the side shifts the image by 40 x 1 / 4 = 10 px: columns 0-53 land in it
    depth = torch.full((64, 64), 4.0)
    count = sources_seeing(depth, K, torch.eye(4), [(K, shifted(1.0), (64, 64))])
    assert count.dtype == torch.float64 and torch.equal(count[:, :54], torch.ones(64, 54, dtype=torch.float64))
    assert float(count[:, 54:].abs().max()) == 0.0
    # a smaller source image holds fewer columns; two sources count twice where both see
    assert float(sources_seeing(depth, K, torch.eye(4), [(K, shifted(1.0), (64, 48))])[0].sum()) == 38
    both = sources_seeing(depth, K, torch.eye(4), [(K, shifted(1.0), (64, 64)), (K, shifted(-1.0), (64, 64))])
    assert float(both[0, 30]) == 2.0 and float(both[0, 5]) == 1.0
    assert seen_by_sources(depth, K, torch.eye(4), [(K, shifted(1.0), (64, 64))]) == 54 / 64


def test_a_source_facing_away_sees_nothing_and_pixels_without_depth_do_not_count():
    away = torch.diag(torch.tensor([-1.0, 1.0, -1.0, 1.0]))
    depth = torch.full((64, 64), 4.0)
    assert float(sources_seeing(depth, K, torch.eye(4), [(K, away, (64, 64))]).max()) == 0.0
    depth[:, 32:] = 0.0  # no depth: left out of the view check's share
    assert seen_by_sources(depth, K, torch.eye(4), [(K, shifted(1.0), (64, 64))]) == 1.0
    assert seen_by_sources(depth, K, torch.eye(4), []) == 0.0
