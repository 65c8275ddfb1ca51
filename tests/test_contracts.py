"""The contracts between the rooms, held to the code: one source of the stages and the size rule, equal to what the
network produces; every reader a config names is a LayoutReader and yields a Sample; every hook the FPN calls is
declared on FeatureAggregation; the variants' weight-free options are what they claim; and docs/architecture.md's
recipe for an aggregation variant works as written."""
import ast
import inspect
import textwrap
from pathlib import Path

import hydra
import pytest
import torch
from helpers.network import make_inputs
from omegaconf import OmegaConf
from torch.utils.data import default_collate

import mvsmamba.data.sample as sample_module
import mvsmamba.models.confidence as confidence_module
import mvsmamba.models.mvsmamba as network_module
import mvsmamba.training.adaptation as adaptation_module
import mvsmamba.utils.stages as stages
import mvsmamba.visualization.probability as probability_module
from mvsmamba.data.layout import READER_MEMBERS, LayoutReader, missing_members
from mvsmamba.data.sample import Batch, Sample
from mvsmamba.models import STAGES, MVSMambaNet
from mvsmamba.models.aggregation import (DeformableAggregation, EpipolarAggregation, FMTAggregation,
                                         FeatureAggregation, MambaAggregation)
from mvsmamba.synthetic import SyntheticDTU

ROOT = Path(__file__).resolve().parents[1]
CONF = ROOT / "conf"
VARIANTS = (MambaAggregation, DeformableAggregation, EpipolarAggregation, FMTAggregation)


# ------------------------------------------------------------------------------------------ stages and size rule

def test_every_room_uses_the_one_source_of_the_stages_and_the_size_rule():
    assert stages.STAGES == tuple(stages.STAGE_SCALES) == ("stage1", "stage2", "stage3", "stage4")
    for module in (sample_module, network_module, confidence_module, probability_module):
        assert module.STAGES is stages.STAGES, module.__name__
    assert STAGES is adaptation_module.ALL_STAGES is stages.STAGES
    assert sample_module.STAGE_SCALES is network_module.STAGE_SCALES is stages.STAGE_SCALES
    assert sample_module.SIZE_MULTIPLE is network_module.SIZE_MULTIPLE is stages.SIZE_MULTIPLE


def test_the_stage_sizes_are_what_the_network_produces_for_a_64x128_input():
    net = MVSMambaNet().eval()
    imgs, proj, depth_values = make_inputs(views=2, height=64, width=128)
    seen = {}
    net.feature.register_forward_hook(lambda module, inputs, result: seen.update(result))
    with torch.no_grad():
        outputs = net(imgs, proj, depth_values)
    features = seen
    assert list(features) == list(stages.STAGES)
    for stage in stages.STAGES:
        size = stages.stage_size(64, 128, stage)
        assert features[stage].shape[-2:] == size, stage
        assert outputs[stage]["depth"].shape[-2:] == size == outputs[stage]["attn_weight"].shape[-2:], stage
        assert outputs[stage]["photometric_confidence"].shape[-2:] == (64, 128), stage
    assert stages.stage_size(64, 128, "stage1") == (64 // 8, 128 // 8)
    # the data's cameras and maps per stage follow the same scales
    maps = sample_module.multiscale(torch.zeros(64, 128).numpy())
    assert {s: m.shape for s, m in maps.items()} == {s: stages.stage_size(64, 128, s) for s in stages.STAGES}


def test_the_size_rule_is_the_networks_own(monkeypatch):
    """A multiple of 32 that is not one of 64 passes the FPN but breaks the coarsest regularizer (1/8, then three
    stride-2 levels): the rule is not stricter than the network needs, and the data refuse the same sizes."""
    assert stages.SIZE_MULTIPLE == 8 * 2 ** 3
    net = MVSMambaNet().eval()
    imgs, proj, depth_values = make_inputs(views=2, height=96, width=128)
    with pytest.raises(ValueError, match="multiple of 64"):
        net(imgs, proj, depth_values)
    with pytest.raises(sample_module.MVSDataError, match="multiple of 64"):
        sample_module.check_image_size(96, 128, "test")
    monkeypatch.setattr(MVSMambaNet, "check_inputs", staticmethod(lambda *args: None))
    with torch.no_grad(), pytest.raises(RuntimeError):
        net(imgs, proj, depth_values)


# ------------------------------------------------------------------------------------------ readers and samples

def reader_targets() -> dict[str, str]:
    """conf/data/<name>.yaml -> the class its ``dataset._target_`` names."""
    found = {}
    for path in sorted((CONF / "data").glob("*.yaml")):
        dataset = OmegaConf.load(path).get("dataset")
        if dataset is not None and "_target_" in dataset:
            found[path.stem] = dataset["_target_"]
    return found


def test_the_configs_name_readers():
    assert {"dtu", "blendedmvs", "colmap", "dtu_test", "photos", "synthetic"} <= set(reader_targets())


@pytest.mark.parametrize("target", sorted(set(reader_targets().values())))
def test_every_reader_a_config_names_is_a_layout_reader(target):
    reader = hydra.utils.get_class(target)
    assert missing_members(reader) == [], target
    assert isinstance(reader.LAYOUT, str) and reader.LAYOUT.strip(), target
    for name in READER_MEMBERS[1:]:
        expected = list(inspect.signature(getattr(LayoutReader, name)).parameters)
        assert list(inspect.signature(getattr(reader, name)).parameters)[:len(expected)] == expected, (target, name)


def test_the_protocol_members_are_listed():
    methods = {name for name, value in vars(LayoutReader).items()
               if inspect.isfunction(value) and value.__module__ == LayoutReader.__module__}
    assert methods | set(LayoutReader.__annotations__) == set(READER_MEMBERS)


def test_a_reader_yields_samples_and_batches_of_the_declared_types(tmp_path):
    reader_class = hydra.utils.get_class(reader_targets()["synthetic"])
    folder = SyntheticDTU(image_size=(64, 64), n_views=4, lights=1, n_sources=3)(tmp_path, ["scan1"])
    reader = reader_class(folder, ["scan1"], "train", n_views=3, lights=[0])
    assert isinstance(reader, LayoutReader)
    samples = [reader[0], reader[1]]
    for sample in samples:
        assert Sample.__required_keys__ <= set(sample) <= Sample.__required_keys__ | Sample.__optional_keys__
        assert sample["imgs"].shape == (3, 3, 64, 64) and sample["imgs"].dtype == torch.float32
        assert set(sample["proj_matrices"]) == set(sample["depth"]) == set(sample["mask"]) == set(stages.STAGES)
        for stage in stages.STAGES:
            assert sample["proj_matrices"][stage].shape == (3, 2, 4, 4)
            assert sample["depth"][stage].shape == stages.stage_size(64, 64, stage)
    batch = default_collate(samples)
    assert Batch.__required_keys__ <= set(batch) <= Batch.__required_keys__ | Batch.__optional_keys__
    assert batch["imgs"].shape == (2, 3, 3, 64, 64) and batch["depth_values"].shape == (2, 2)
    assert batch["ref_view"].shape == (2,) and batch["src_views"].shape == (2, 2)
    assert isinstance(batch["scan"], list) and isinstance(batch["filename"], list)
    assert batch["proj_matrices"]["stage1"].shape == (2, 3, 2, 4, 4)


# ------------------------------------------------------------------------------------------ the aggregation's hooks

def _aggregation_attributes(path: Path) -> set[str]:
    """Attributes read of ``aggregation`` or ``self.aggregation`` in a source file, and the names given to
    getattr/hasattr on them."""
    found = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Attribute):
            owner = node.value
            if (isinstance(owner, ast.Name) and owner.id == "aggregation") or (
                    isinstance(owner, ast.Attribute) and owner.attr == "aggregation"):
                found.add(node.attr)
        if isinstance(node, ast.Call) and isinstance(node.func, ast.Name) and node.func.id in ("getattr", "hasattr"):
            assert ast.unparse(node.args[0]) not in ("aggregation", "self.aggregation"), (
                f"{path.name}: {ast.unparse(node)} asks the aggregation for an undeclared hook")
    return found


def test_every_hook_the_fpn_and_the_network_ask_for_is_declared_on_the_base_class():
    models = ROOT / "src" / "mvsmamba" / "models"
    asked = _aggregation_attributes(models / "fpn.py") | _aggregation_attributes(models / "mvsmamba.py")
    assert {"encoder", "decoder", "outputs", "replaces_output_convs"} <= asked
    for hook in asked:
        assert hook in vars(FeatureAggregation), hook
        assert f"{hook}`" in inspect.getdoc(FeatureAggregation), f"the base class's docstring does not say {hook}"


#: a value other than the default for every weight-free option of every variant
OTHER_VALUES = {
    MambaAggregation: {"sdm_scales": (1, 2), "scan": "vmamba", "reference_first": False, "dynamic": False,
                       "subgrid_table": "equation", "overlap": "mean", "sdm_token_layout": "authors",
                       "scan_backend": "reference"},
    EpipolarAggregation: {"heads": 8, "dropout": 0.0, "slope_step": 0.2, "intercept_step": 5.0, "line_width": 2.0,
                          "max_unique": 100},
    FMTAggregation: {"nhead": 4},
    DeformableAggregation: {},
}
CHANNELS = dict(encoder_channels=(64, 32, 16, 8), decoder_channels=64)


@pytest.mark.parametrize("variant", VARIANTS, ids=lambda v: v.__name__)
def test_the_weight_free_options_own_no_weights_and_are_attributes(variant):
    assert set(variant.WEIGHT_FREE_OPTIONS) == set(OTHER_VALUES[variant])
    assert set(variant.INTERCHANGEABLE_OPTIONS) <= set(variant.WEIGHT_FREE_OPTIONS)
    parameters = inspect.signature(variant).parameters
    torch.manual_seed(0)
    reference = variant(**CHANNELS)
    for name, value in OTHER_VALUES[variant].items():
        assert name in parameters, name
        assert getattr(reference, name) == parameters[name].default, name
        other = variant(**CHANNELS, **{name: value})
        assert getattr(other, name) == value, name
        other.load_state_dict(reference.state_dict(), strict=True)


def test_the_sdm_token_layout_attribute_switches_the_module():
    aggregation = MambaAggregation(**CHANNELS)
    aggregation.sdm_token_layout = "authors"
    assert aggregation.sdm.token_layout == "authors" == aggregation.sdm_token_layout


# ------------------------------------------------------------------------------------------ the recipe

TOY_VARIANT = '''
import torch
from torch import nn

from mvsmamba.models.aggregation.base import FeatureAggregation


class MyAggregation(FeatureAggregation):
    """A 1x1 convolution added to the decoder feature at the coarsest scale, scaled by ``gain``."""

    WEIGHT_FREE_OPTIONS = ("gain",)

    def __init__(self, encoder_channels, decoder_channels, *, width=64, gain=1.0):
        super().__init__()
        self.gain = gain
        self.mix = nn.Conv2d(decoder_channels, width, 1)

    def decoder(self, scale, features):
        return features + self.gain * self.mix(features) if scale == 0 else features
'''


def test_the_recipe_for_an_aggregation_variant_works_as_written(compose_config, tmp_path, monkeypatch):
    """docs/architecture.md "An aggregation variant", followed literally: the class in a module of its own (here on
    sys.path instead of models/aggregation/), its config in an aggregation/ config folder, chosen by name."""
    package = tmp_path / "toy_package"
    package.mkdir()
    (package / "my_variant.py").write_text(textwrap.dedent(TOY_VARIANT))
    monkeypatch.syspath_prepend(str(package))
    recipe = (ROOT / "docs" / "architecture.md").read_text()
    config = recipe.split("```yaml\n", 1)[1].split("```", 1)[0]
    config = textwrap.dedent(config).replace("mvsmamba.models.aggregation.my_variant", "my_variant")
    (tmp_path / "conf" / "aggregation").mkdir(parents=True)
    (tmp_path / "conf" / "aggregation" / "my_variant.yaml").write_text(config)

    cfg = compose_config("train", ["debug=tiny", "aggregation=my_variant",
                                   f"hydra.searchpath=[file://{tmp_path / 'conf'}]"])
    assert cfg.aggregation._target_ == "my_variant.MyAggregation" and cfg.aggregation._partial_
    module = hydra.utils.instantiate(cfg.model)
    net = module.net
    assert type(net.feature.aggregation).__name__ == "MyAggregation"
    assert sum(p.numel() for p in net.feature.aggregation.parameters()) == 64 * 64 + 64
    imgs, proj, depth_values = make_inputs(views=3)
    out = net.train()(imgs, proj, depth_values)
    assert out["depth"].shape == (1, 64, 128)
    out["stage1"]["attn_weight"].square().mean().backward()
    assert net.feature.aggregation.mix.weight.grad is not None
