"""A rerun after a failed evaluation continues in the same output folder (issue: the producer record of a run that
wrote no view refused the rerun its own message advised)."""
import json

import numpy as np
import pytest

from mvsmamba.data.io import MVSDataError, write_pfm
from mvsmamba.fusion.scan import view_paths, write_view_stems
from mvsmamba.training.callbacks.predictions import PRODUCER_FILE, claim_output_dir, record_path


def test_a_producer_record_without_views_is_replaced_and_one_with_views_is_not(tmp_path):
    first, second = {"data": {"eval_n_views": 5}}, {"data": {"eval_n_views": 4}}
    claim_output_dir(tmp_path, first, overwrite=False)  # the failed run: a record, no view
    ident = claim_output_dir(tmp_path, second, overwrite=False)  # the rerun with eval.n_views=4
    assert json.loads((tmp_path / PRODUCER_FILE).read_text())["producer"] == second
    scan = tmp_path / "photos"
    record_path(scan, 0).parent.mkdir(parents=True)
    record_path(scan, 0).write_text(json.dumps({"producer": ident}))
    with pytest.raises(MVSDataError, match=r"another producer \(differs in: data\)"):
        claim_output_dir(tmp_path, first, overwrite=False)


def test_views_named_after_photos_keep_their_names_across_runs(tmp_path):
    write_view_stems(tmp_path, {3: "IMG_10"})
    write_view_stems(tmp_path, {0: "IMG_5"})  # a later batch adds, the earlier names stay
    assert view_paths(tmp_path, 3)["depth"] == tmp_path / "depth_est" / "IMG_10.pfm"
    assert view_paths(tmp_path, 0)["cam"] == tmp_path / "cams" / "IMG_5_cam.txt"
    assert view_paths(tmp_path, 7)["depth"].name == "00000007.pfm"  # not named: the MVSNet layout
    write_pfm(view_paths(tmp_path, 3)["depth"], np.ones((2, 2), np.float32))
    assert record_path(tmp_path, 3).name == "IMG_10.json"
