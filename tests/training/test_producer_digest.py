"""The producer's weights digest keeps its value (prediction folders written before name it), and it and the
checkpoint content digest read tensors alike (checkpoints.digest.tensor_bytes)."""
import torch

from mvsmamba.checkpoints.digest import content_sha256, weights_digest


def tiny_state_dict() -> dict[str, torch.Tensor]:
    return {"b": torch.arange(6, dtype=torch.float32).reshape(2, 3), "a": torch.tensor([1, -2, 3]),
            "c": torch.tensor(0.5, dtype=torch.float64), "e": torch.zeros(0),
            "t": torch.arange(6, dtype=torch.float32).reshape(2, 3).t()}  # not contiguous


def test_the_weights_digest_is_the_one_prediction_folders_record():
    # the value training.callbacks.predictions.weights_digest gave before the digests shared their tensor walk
    assert weights_digest(tiny_state_dict()) == "7daf7ce073af221e"


def test_the_content_digest_is_the_one_checkpoints_carry():
    state = {**tiny_state_dict(), "h": torch.ones(2, dtype=torch.bfloat16)}
    assert content_sha256(state) == "9ffc157a67dd3b0134b90b28e4b0793e7a7a8f317bb8149c6f14c9a0fe7000df"


def test_a_changed_weight_changes_the_digest():
    state = tiny_state_dict()
    state["b"] = state["b"].clone()
    state["b"][0, 0] = 1e-7
    assert weights_digest(state) != "7daf7ce073af221e"
