"""Property-based checks (hypothesis) of the scan tables: every table visits every pixel the same number of times,
and merge undoes scan."""
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from mvsmamba.models.aggregation.scans import (PEER_PAIR_SCANS, SINGLE_DIRECTIONS, SUBGRID_TABLES, merge,
                                               pair_directions, scan, scan_indices)

SCAN_TABLES = st.one_of(
    st.builds(lambda i, ref, dyn, table: pair_directions(i, reference_first=ref, dynamic=dyn, subgrid_table=table),
              st.integers(0, 9), st.booleans(), st.booleans(), st.sampled_from(sorted(SUBGRID_TABLES))),
    st.sampled_from([(name, directions) for name, directions in PEER_PAIR_SCANS.items()]).map(lambda x: x[1]),
)


@settings(max_examples=80, deadline=None)
@given(directions=SCAN_TABLES, h=st.integers(1, 9).map(lambda x: 2 * x), w=st.integers(1, 9).map(lambda x: 2 * x),
       channels=st.integers(1, 4))
def test_pair_scans_visit_every_pixel_equally_often_and_merge_undoes_them(directions, h, w, channels):
    indices = scan_indices(h, w, directions)
    tokens = 2 * h * w
    visits = torch.bincount(indices.flatten(), minlength=tokens)
    assert visits.min() == visits.max() >= 1  # 1: each pixel once per direction set; VMamba: 4 times
    x = torch.randn(2, tokens, channels)
    torch.testing.assert_close(merge(scan(x, indices), indices, tokens), x * visits[0], rtol=0, atol=0)


@settings(max_examples=30, deadline=None)
@given(h=st.integers(1, 9).map(lambda x: 2 * x), w=st.integers(1, 9).map(lambda x: 2 * x))
def test_single_view_scans_visit_every_pixel_equally_often(h, w):
    indices = scan_indices(h, w, SINGLE_DIRECTIONS)
    visits = torch.bincount(indices.flatten(), minlength=h * w)
    assert visits.min() == visits.max() >= 1
    x = torch.randn(1, h * w, 3)
    torch.testing.assert_close(merge(scan(x, indices), indices, h * w), x * visits[0], rtol=0, atol=0)
