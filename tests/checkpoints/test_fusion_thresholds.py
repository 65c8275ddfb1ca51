"""The fusion thresholds that suit a checkpoint travel in its record: calibrated per view count, looked up by the
run's view count, written with a renewed content digest."""
import torch

from mvsmamba.checkpoints import RECORD_KEY, read_checkpoint
from mvsmamba.checkpoints.digest import stamp
from mvsmamba.checkpoints.records import fusion_threshold
from mvsmamba.tools.fusion_thresholds import write_into
from mvsmamba.training.confidence_fit import calibrate


def test_each_view_count_keeps_the_share_the_reference_threshold_keeps_at_five_views():
    generator = torch.Generator().manual_seed(0)
    five = torch.rand(100_000, generator=generator)                 # 50 % above 0.5
    three = torch.rand(100_000, generator=generator) * 0.6          # lower with fewer views
    fusion = calibrate({5: five, 3: three})
    assert abs(fusion["kept"] - 0.5) < 0.01
    assert fusion["thresholds"]["5"] == 0.5 and abs(fusion["thresholds"]["3"] - 0.3) < 0.01
    assert list(fusion["thresholds"]) == ["3", "5"]


def test_the_lookup_takes_the_largest_calibrated_count_at_most_the_runs_and_none_without_a_record():
    record = {"fusion": {"thresholds": {"2": 0.2, "3": 0.27, "5": 0.5}}}
    assert fusion_threshold(record, 3) == (0.27, 3)
    assert fusion_threshold(record, 4) == (0.27, 3)
    assert fusion_threshold(record, 9) == (0.5, 5)
    assert fusion_threshold({"fusion": {"thresholds": {"3": 0.3}}}, 2) == (0.3, 3)
    assert fusion_threshold({}, 5) is None and fusion_threshold(None, 5) is None


def test_written_thresholds_read_back_and_the_digest_still_holds(tmp_path):
    path = tmp_path / "run.ckpt"
    torch.save(stamp({"state_dict": {"w": torch.arange(4.0)}, RECORD_KEY: {"format_version": 2}}), path)
    write_into(path, {"confidence": "ranking", "thresholds": {"3": 0.25, "5": 0.5}})
    record = read_checkpoint(path, allow_pickle=True)[RECORD_KEY]  # refuses a file whose digest does not hold
    assert fusion_threshold(record, 3) == (0.25, 3)
