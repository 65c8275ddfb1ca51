"""Records written before classes moved still build, and their runs keep the fingerprint of the same experiment:
the record of the first shipped checkpoint (fixtures/record_before_the_moves.json: its network, choices, data and
run experiment without its scene lists, as written on 2026-12-17) names the old paths (mvsmamba.data.synthetic..., losses.CrossEntropyLoss)."""
import json
from pathlib import Path

from mvsmamba.checkpoints.records import build_network, network_of, recorded_data
from mvsmamba.runs.identity import MOVED_TARGETS, current_target, fingerprint, with_current_targets


def test_old_paths_map_to_todays_classes_and_new_paths_stay():
    assert current_target("mvsmamba.data.synthetic.generator.SyntheticDTU") == "mvsmamba.synthetic.dtu_like.SyntheticDTU"
    assert current_target("mvsmamba.data.synthetic.SyntheticDTU") == "mvsmamba.synthetic.SyntheticDTU"
    assert current_target("mvsmamba.testing.colmap_layout.write_colmap_model") == \
        "mvsmamba.synthetic.colmap_layout.write_colmap_model"
    assert current_target("mvsmamba.models.losses.CrossEntropyLoss") == "mvsmamba.models.losses.DepthCrossEntropyLoss"
    assert current_target("mvsmamba.models.losses.CrossEntropyLossX") == "mvsmamba.models.losses.CrossEntropyLossX"
    assert all(current_target(new) == new for new in MOVED_TARGETS.values())


def test_an_old_record_keeps_its_fingerprint_and_builds():
    old = {"loss": {"_target_": "mvsmamba.models.losses.CrossEntropyLoss"},
           "data": {"generator": {"_target_": "mvsmamba.data.synthetic.transfer.SyntheticTransfer"}}, "seed": 0}
    assert fingerprint(old) == fingerprint(with_current_targets(old))
    checkpoint = {"mvsmamba": json.loads((Path(__file__).parent / "fixtures" / "record_before_the_moves.json").read_text())}
    raw = checkpoint["mvsmamba"]["network"]["loss"]["_target_"]
    assert raw == "mvsmamba.models.losses.CrossEntropyLoss"  # written before the rename
    network = network_of(checkpoint)
    assert network["loss"]["_target_"] == "mvsmamba.models.losses.DepthCrossEntropyLoss"
    assert recorded_data(checkpoint["mvsmamba"])[1]["generator"]["_target_"] == \
        "mvsmamba.synthetic.transfer.SyntheticTransfer"
    assert sum(p.numel() for p in build_network(network).parameters()) == 1_310_652
