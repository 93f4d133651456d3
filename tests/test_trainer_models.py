"""The HardNet family: shapes, unit outputs, parameter counts of the thesis table, keys."""

import math
import os

import pytest
import torch

from trainer.architectures import THESIS_PARAMETERS_M
from trainer.models import ARCHITECTURES, HardNetFamily, n_parameters


@pytest.mark.parametrize("name", list(ARCHITECTURES))
def test_outputs_are_unit_descriptors(name):
    torch.manual_seed(0)
    m = HardNetFamily(name).eval()
    y = m(torch.rand(3, m.in_channels, m.input_size, m.input_size) * 255)
    assert y.shape == (3, m.dim) and torch.allclose(y.norm(dim=1), torch.ones(3), atol=1e-5)
    first = "colour.0.weight" if ARCHITECTURES[name].colour else "features.0.weight"
    assert next(iter(m.state_dict())) == first


@pytest.mark.parametrize("name", list(THESIS_PARAMETERS_M))
def test_parameter_counts_match_the_thesis_table(name):
    """Table "Variants of the HardNet architecture" prints counts cut after one decimal."""
    printed = THESIS_PARAMETERS_M[name]
    decimals = len(printed.partition(".")[2])
    n = n_parameters(HardNetFamily(name))
    assert math.floor(n / 1e6 * 10**decimals) == round(float(printed) * 10**decimals), n


def test_hardnet9_is_the_thesis_layout():
    m = HardNetFamily("HardNet9")
    widths = [c.out_channels for c in m.features if isinstance(c, torch.nn.Conv2d)]
    strides = [c.stride[0] for c in m.features if isinstance(c, torch.nn.Conv2d)]
    assert widths == [32, 32, 64, 64, 128, 128, 256, 256, 256] and m.dim == 256
    assert strides == [1, 1, 2, 1, 1, 2, 1, 1, 1]
    assert HardNetFamily("HardNet8-512").dim == 512


def test_input_size_and_final_pooling_variants_are_the_thesis_tables():
    """Tables "isize" (stride 2 in HardNet8's penultimate layer; a 6x6 head for 48 px) and
    "finalpool" (the 8x8x256 head replaced)."""

    def layers(name):
        convs = [c for c in HardNetFamily(name).features if isinstance(c, torch.nn.Conv2d)]
        return [(c.out_channels, c.kernel_size[0], c.stride[0], c.padding[0]) for c in convs]

    h8 = layers("HardNet8")
    assert h8[-1] == (256, 8, 1, 0) and h8[-2] == (256, 3, 1, 1)
    assert layers("HardNet8-in64") == h8[:-2] + [(256, 3, 2, 1), (256, 8, 1, 0)]
    assert layers("HardNet8-in48") == h8[:-2] + [(256, 3, 2, 1), (256, 6, 1, 0)]
    assert [HardNetFamily(n).input_size for n in ("HardNet8-in48", "HardNet8-in64")] == [48, 64]
    assert layers("HardNet8-local4")[-1] == (16, 4, 4, 0)  # 2 x 2 cells of 16
    assert layers("HardNet8-local3")[-1] == (16, 3, 2, 1)  # 4 x 4 cells of 16
    assert layers("HardNet8-rf1")[-2:] == [(256, 3, 2, 1), (256, 4, 1, 0)]
    assert layers("HardNet8-rf2")[-3:] == [(256, 3, 2, 1)] * 2 + [(256, 2, 1, 0)]
    assert layers("HardNet8-rf3")[-4:] == [(256, 3, 1, 0)] * 3 + [(256, 2, 1, 0)]
    assert layers("HardNet8-maxpool") == h8[:-1]  # no learned head at all
    dims = {n: HardNetFamily(n).dim for n in ("HardNet8-local4", "HardNet8-local3")}
    assert dims == {"HardNet8-local4": 64, "HardNet8-local3": 256}
    pool = HardNetFamily("HardNet8-maxpool").eval()
    body = torch.nn.Sequential(*list(pool.features)[:-2])  # up to the ReLU before Dropout
    x = torch.rand(2, 1, 32, 32) * 255
    with torch.no_grad():
        want = body(pool.normalise_input(x)).amax(dim=(2, 3))
        assert torch.allclose(pool(x), torch.nn.functional.normalize(want, dim=1), atol=1e-5)


def test_input_normalisation_makes_brightness_irrelevant():
    m = HardNetFamily("HardNet").eval()
    x = torch.rand(2, 1, 32, 32)
    assert torch.allclose(m(x), m(x * 3 + 40), atol=1e-4)


def test_bad_input_shape_is_refused():
    with pytest.raises(ValueError, match="32, 32"):
        HardNetFamily("HardNet")(torch.zeros(2, 1, 64, 64))
    with pytest.raises(ValueError, match="unknown model"):
        HardNetFamily("ResNet")


def test_state_dicts_round_trip_with_kornia():
    KF = pytest.importorskip("kornia.feature")
    torch.manual_seed(0)
    ours, theirs = HardNetFamily("HardNet").eval(), KF.HardNet(pretrained=False).eval()
    theirs.load_state_dict(ours.state_dict(), strict=True)
    x = torch.rand(4, 1, 32, 32)
    assert torch.allclose(ours(x), theirs(x), atol=1e-5)
    back = HardNetFamily("HardNet").eval()
    back.load_state_dict(KF.HardNet(pretrained=False).state_dict(), strict=True)
    # kornia's HardNet8 is our HardNet8-512 followed by a PCA kept as buffers (issue 6)
    h8 = KF.HardNet8(pretrained=False)
    missing = h8.load_state_dict(HardNetFamily("HardNet8-512").state_dict(), strict=False)
    assert set(missing.missing_keys) == {"components", "mean"} and not missing.unexpected_keys


VARIANTS = [n for n in ARCHITECTURES if n.startswith("HardNet8-") and n != "HardNet8-512"]


def test_every_variant_trains_saves_reloads_and_scripts(tmp_path):
    """Each model of tables "isize" and "finalpool" trains a step on AMOS patches cut at
    its own input size, and its run's model, reloaded, is its TorchScript export."""
    from tests.test_trainer_data import amos_file
    from trainer.cli import load_run_model
    from trainer.config import DatasetSpec, TrainConfig
    from trainer.train import train

    path = amos_file(tmp_path / "a.pt", n_views=2, sets_per_view=6, n_imgs=3)
    for name in VARIANTS:
        run = str(tmp_path / name)
        cfg = TrainConfig(
            datasets=(DatasetSpec(path),),
            model=name,
            batch_size=6,
            pairs_per_epoch=6,
            epochs=1,
            sampler="uniform",
            threads=1,
            log_every=1,
            sift_baseline=False,
        )
        assert train(cfg, run)["state"] == "done", name
        model, side = load_run_model(run), HardNetFamily(name).input_size
        x = torch.rand(5, model.in_channels, side, side) * 255
        with torch.no_grad():
            y = model(x)
            assert y.shape == (5, model.dim) and torch.isfinite(y).all(), name
            script = torch.jit.load(os.path.join(run, "model.ts"))
            assert (script(x) - y).abs().max() <= 1e-3, name


def test_rgb_models_are_the_thesis_modality_table():
    """Table "modality": HardNet8 on 3 input channels, and HardNet8 behind the learned
    colour conversion (1x1 3 -> 10, BatchNorm without affine, tanh, 1x1 10 -> 1, tanh)."""
    plain = HardNetFamily("HardNet8-rgb")
    assert plain.in_channels == 3 and plain.features[0].in_channels == 3
    assert len(plain.colour) == 0
    learned = HardNetFamily("HardNet8-rgb-learned")
    c = list(learned.colour)
    assert [type(m).__name__ for m in c] == ["Conv2d", "BatchNorm2d", "Tanh", "Conv2d", "Tanh"]
    assert (c[0].in_channels, c[0].out_channels, c[0].kernel_size, c[0].bias) == (
        3,
        10,
        (1, 1),
        None,
    )
    assert not c[1].affine and (c[3].in_channels, c[3].out_channels) == (10, 1)
    assert learned.features[0].in_channels == 1  # HardNet8 itself, unchanged
    grey = n_parameters(HardNetFamily("HardNet8"))
    assert n_parameters(learned) - grey == 3 * 10 + 10 + 1
    assert n_parameters(plain) - grey == 2 * 32 * 9


def test_rgb_input_is_normalised_per_channel():
    """Each channel gets zero mean and unit std on its own: a gain and offset of one channel
    (a colour cast) changes nothing."""
    torch.manual_seed(0)
    m = HardNetFamily("HardNet8-rgb-learned").eval()
    x = torch.rand(4, 3, 32, 32) * 200
    cast = (
        x * torch.tensor([1.3, 1.0, 0.6])[:, None, None]
        + torch.tensor([10.0, 0, -5])[:, None, None]
    )
    with torch.no_grad():
        assert torch.allclose(m(x), m(cast), atol=1e-4)
    with pytest.raises(ValueError, match=r"\(B, 3, 32, 32\)"):
        m(torch.rand(2, 1, 32, 32))
