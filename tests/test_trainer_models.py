"""The HardNet family: shapes, unit outputs, parameter counts of the thesis table, keys."""

import math

import pytest
import torch

from trainer.architectures import THESIS_PARAMETERS_M
from trainer.models import ARCHITECTURES, HardNetFamily, n_parameters


@pytest.mark.parametrize("name", list(ARCHITECTURES))
def test_outputs_are_unit_descriptors(name):
    torch.manual_seed(0)
    m = HardNetFamily(name).eval()
    y = m(torch.rand(3, 1, 32, 32) * 255)
    assert y.shape == (3, m.dim) and torch.allclose(y.norm(dim=1), torch.ones(3), atol=1e-5)
    assert next(iter(m.state_dict())) == "features.0.weight"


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
