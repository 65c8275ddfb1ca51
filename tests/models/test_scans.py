"""Scan/merge tables: exact orders, merge o scan = identity, coverage, reference-first."""
import itertools

import pytest
import torch

from mvsmamba.models.aggregation.scans import (
    DYNAMIC_SUBGRIDS,
    SINGLE_DIRECTIONS,
    merge,
    pair_directions,
    scan,
    scan_indices,
)


def slicing_pair_scan(ref, src, subgrids, reference_first=True):
    """Plain re-statement of the DM scan with canvases and slicing: (C, h, w) x2 -> (4, L, C)."""
    first, second = (ref, src) if reference_first else (src, ref)
    wide = torch.cat([first, second], dim=2)       # [first | second]
    wide_rev = torch.cat([second, first], dim=2)   # [second | first]
    tall = torch.cat([first, second], dim=1)       # [first ; second]
    tall_rev = torch.cat([second, first], dim=1)
    (a0, b0), (a1, b1), (a2, b2), (a3, b3) = subgrids
    seqs = [
        wide[:, a0::2, b0::2].transpose(1, 2).reshape(ref.shape[0], -1),
        wide_rev[:, a1::2, b1::2].transpose(1, 2).reshape(ref.shape[0], -1).flip(1),
        tall[:, a2::2, b2::2].reshape(ref.shape[0], -1),
        tall_rev[:, a3::2, b3::2].reshape(ref.shape[0], -1).flip(1),
    ]
    return torch.stack(seqs).transpose(1, 2)


def test_dynamic_subgrids_form_a_latin_square():
    cells = {(0, 0), (0, 1), (1, 0), (1, 1)}
    for row in DYNAMIC_SUBGRIDS:
        assert set(row) == cells
    for column in zip(*DYNAMIC_SUBGRIDS):
        assert set(column) == cells


@pytest.mark.parametrize("source_index", range(6))
@pytest.mark.parametrize("h,w", [(2, 2), (4, 6), (8, 12)])
def test_pair_scan_matches_slicing_definition(source_index, h, w):
    c = 3
    ref, src = torch.randn(c, h, w), torch.randn(c, h, w)
    indices = scan_indices(h, w, pair_directions(source_index))
    tokens = torch.cat([ref.flatten(1), src.flatten(1)], dim=1).t()[None]
    expected = slicing_pair_scan(ref, src, DYNAMIC_SUBGRIDS[source_index % 4])
    torch.testing.assert_close(scan(tokens, indices)[0], expected, rtol=0, atol=0)


@pytest.mark.parametrize("reference_first,dynamic", itertools.product([True, False], [True, False]))
def test_pair_merge_inverts_scan_and_visits_every_pixel_once(reference_first, dynamic):
    h, w = 6, 8
    for source_index in range(4):
        indices = scan_indices(h, w, pair_directions(source_index, reference_first=reference_first, dynamic=dynamic))
        assert indices.shape == (4, h * w // 2)
        assert torch.equal(indices.flatten().sort().values, torch.arange(2 * h * w))
        tokens = torch.randn(2, 2 * h * w, 5)
        torch.testing.assert_close(merge(scan(tokens, indices), indices, 2 * h * w), tokens, rtol=0, atol=0)


@pytest.mark.parametrize("reference_first", [True, False])
def test_centre_view_tokens_come_first_in_every_direction(reference_first):
    h, w = 4, 6
    indices = scan_indices(h, w, pair_directions(1, reference_first=reference_first))
    is_reference = indices < h * w
    half = indices.shape[1] // 2
    assert bool(is_reference[:, :half].all() == reference_first)
    assert bool(is_reference[:, half:].any() != reference_first)


def test_static_scan_uses_the_pattern_of_source_zero():
    assert all(pair_directions(k, dynamic=False) == pair_directions(0) for k in range(5))
    assert pair_directions(1) != pair_directions(0)


def test_single_view_skip_scan_orders():
    h, w = 4, 6
    image = torch.arange(h * w).view(h, w)
    indices = scan_indices(h, w, SINGLE_DIRECTIONS)
    assert torch.equal(indices[0], image[0::2, 0::2].reshape(-1))
    assert torch.equal(indices[1], image[1::2, 0::2].t().reshape(-1))
    assert torch.equal(indices[2], image[0::2, 1::2].reshape(-1))
    assert torch.equal(indices[3], image[1::2, 1::2].t().reshape(-1))
    assert torch.equal(indices.flatten().sort().values, torch.arange(h * w))


def test_paper_equation_table_is_a_latin_square_that_agrees_with_the_release_on_direction_one():
    from mvsmamba.models.aggregation.scans import SUBGRID_TABLES

    equation = SUBGRID_TABLES["equation"]
    cells = {(0, 0), (0, 1), (1, 0), (1, 1)}
    assert all(set(row) == cells for row in equation) and all(set(col) == cells for col in zip(*equation))
    assert [row[0] for row in equation] == [row[0] for row in DYNAMIC_SUBGRIDS]
    assert equation[0] == ((1, 0), (1, 1), (0, 0), (0, 1))
    indices = scan_indices(4, 6, pair_directions(2, subgrid_table="equation"))
    assert torch.equal(indices.flatten().sort().values, torch.arange(48))
    with pytest.raises(ValueError, match="subgrid_table"):
        pair_directions(0, subgrid_table="nope")
