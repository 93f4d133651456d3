"""Trainer inputs: config, datasets, samplers (reproducible, thesis semantics), batched
augmentation, schedules and PCA. Tiny hand-made patch files, no pipeline run needed."""

import json

import numpy as np
import pytest
import torch

from pipeline.config import ConfigError
from pipeline.patchsets.file import PatchFileError, save_brown, save_patches
from trainer.augment import prepare, to_input
from trainer.config import DatasetSpec, TrainConfig
from trainer.data import load_amos, load_brown
from trainer.models import HardNetPCA
from trainer.pca import fit_pca
from trainer.samplers import Mixture, make_sampler, split_batch
from trainer.session import lr_at


def amos_file(
    path,
    n_views=4,
    sets_per_view=12,
    n_imgs=5,
    short_view=None,
    seed=0,
    collisions=False,
    channels=1,
):
    """A small AMOS Patches file: textured sets, per-image brightness/contrast changes
    (`channels` 3: RGB, each channel its own texture)."""
    rng = np.random.default_rng(seed)
    n = n_views * sets_per_view
    base = rng.uniform(0, 255, (n, 1, channels, 96, 96))
    gain = rng.uniform(0.6, 1.4, (1, n_imgs, 1, 1, 1))
    noise = rng.normal(0, 5, (n, n_imgs, channels, 96, 96))
    ps = np.clip(base * gain + noise, 0, 255).astype(np.uint8)
    cams = np.repeat(np.arange(n_views), sets_per_view)
    mask = np.ones((n, n_imgs), bool)
    if short_view is not None:
        mask[cams == short_view, n_imgs - 2 :] = False
    lafs = np.zeros((n, 2, 3), np.float32)
    lafs[:, 0, 0] = lafs[:, 1, 1] = 30
    lafs[:, 0, 2] = np.tile(np.arange(sets_per_view) * 20.0, n_views)
    lafs[:, 1, 2] = 50
    coll = None
    if collisions:  # neighbours along x (squares of 40 px, 20 px apart) collide
        coll = [
            [
                j
                for j in range(n)
                if j != i and cams[j] == cams[i] and abs(lafs[j, 0, 2] - lafs[i, 0, 2]) < 40
            ]
            for i in range(n)
        ]
    save_patches(str(path), ps, lafs, cams, [f"v{i}" for i in range(n_views)], mask, coll)
    return str(path)


@pytest.fixture
def amos(tmp_path):
    return load_amos(amos_file(tmp_path / "a.pt", short_view=3))


def test_config_refuses_unknown_and_wrong_settings(tmp_path):
    with pytest.raises(ConfigError, match="unknown setting.*batchsize"):
        TrainConfig.from_dict({"batchsize": 3})
    with pytest.raises(ConfigError, match="sampler must be one of"):
        TrainConfig.from_dict({"sampler": "random"})
    with pytest.raises(ConfigError, match="batch_size must be a whole number"):
        TrainConfig.from_dict({"batch_size": "big"})
    p = tmp_path / "c.json"
    p.write_text(json.dumps({"datasets": ["x.pt"], "lr": 3}))
    cfg = TrainConfig.load(str(p), ["model=HardNet8", "batch_size=64"])
    assert (cfg.model, cfg.batch_size, cfg.lr) == ("HardNet8", 64, 3.0)
    assert cfg.datasets == (DatasetSpec("x.pt"),)
    assert TrainConfig.from_dict(json.loads(cfg.to_json())) == cfg  # config.json round trip
    p.write_text("{not json")
    with pytest.raises(ConfigError, match="not JSON"):
        TrainConfig.load(str(p))


def test_amos_table_follows_the_mask(amos):
    assert amos.index.table.shape == (48, 5) and amos.patches.shape == (240, 1, 96, 96)
    assert (amos.index.counts[amos.groups == 3] == 3).all()
    sets, cols = np.array([0, 40]), np.array([[0, 2], [1, 2]])
    got = amos.gather(sets, cols)
    assert torch.equal(got[1, 0], amos.patches[40 * 5 + 1])
    with pytest.raises(IndexError):
        amos.gather(np.array([40]), np.array([[0, 4]]))  # view 3 has no 5th image


def test_brown_groups_by_label_and_bad_files_are_refused(tmp_path):
    labels = np.array([5, 1, 5, 1, 1, 9])
    save_brown(
        str(tmp_path / "b.pt"),
        np.arange(6, dtype=np.uint8)[:, None, None].repeat(64, 1).repeat(64, 2),
        labels,
        np.zeros((0, 3)),
    )
    b = load_brown(str(tmp_path / "b.pt"))
    assert b.n_sets == 3 and sorted(b.index.counts.tolist()) == [1, 2, 3]
    assert set(b.usable(2).tolist()) == {0, 1}  # label 9 has one patch: no positive
    torch.save({"patch_sets": torch.zeros(2, 2, 1, 96, 96)}, tmp_path / "bad.pt")
    with pytest.raises(PatchFileError, match="missing"):
        load_amos(str(tmp_path / "bad.pt"))
    (tmp_path / "junk.pt").write_bytes(b"not a torch file")
    with pytest.raises(PatchFileError, match="cannot read"):
        load_amos(str(tmp_path / "junk.pt"))


def mapping_of(tensor: torch.Tensor) -> str:
    """The file behind the memory mapping that holds `tensor`'s bytes ("" for anonymous
    memory), from /proc/self/maps."""
    ptr = tensor.untyped_storage().data_ptr()
    with open("/proc/self/maps") as f:
        for line in f:
            fields = line.split()
            lo, hi = (int(x, 16) for x in fields[0].split("-"))
            if lo <= ptr < hi:
                return fields[5] if len(fields) > 5 else ""
    return ""


def resident(tensor: torch.Tensor) -> int:
    """Bytes of the mapping holding `tensor` that are in this process's page tables."""
    ptr, inside = tensor.untyped_storage().data_ptr(), False
    with open("/proc/self/smaps") as f:
        for line in f:
            head = line.split()[0]
            if "-" in head and not head.endswith(":"):
                lo, hi = (int(x, 16) for x in head.split("-"))
                inside = lo <= ptr < hi
            elif inside and head == "Rss:":
                return int(line.split()[1]) * 1024
    return 0


def test_patch_files_are_mapped_not_read(tmp_path, monkeypatch):
    """A patch file larger than memory must open: its patches stay in the file (mapped),
    a batch reads only its own, and the result equals reading the file whole."""
    path = amos_file(tmp_path / "a.pt", short_view=3)
    amos = load_amos(path)
    assert mapping_of(amos.patches) == path
    whole = torch.load(path, weights_only=True)["patch_sets"]
    sets, cols = np.array([0, 7, 40]), np.array([[0, 2], [1, 4], [2, 0]])
    want = torch.stack([whole[s, c] for s, c in zip(sets, cols)])
    assert torch.equal(amos.gather(sets, cols), want)
    assert mapping_of(amos.gather(sets, cols)) != path  # a batch is a copy, not the file
    # what a batch touched is let go again past the budget: RSS stays bounded, data intact
    everything = amos.gather(np.arange(48), np.zeros((48, 1), int))
    assert resident(amos.patches) >= everything.numel()
    monkeypatch.setattr("trainer.data.RESIDENT_BUDGET", 1)
    amos._read(1)  # what `gather` does first: over budget, so every page is let go
    assert resident(amos.patches) == 0
    assert torch.equal(amos.gather(sets, cols), want)  # read again from the file
    assert torch.equal(amos.gather(np.arange(48), np.zeros((48, 1), int)), everything)
    # a file of torch's pre-zip format cannot be mapped: it is read whole, same content
    legacy = tmp_path / "legacy.pt"
    torch.save(
        tuple(torch.load(path, weights_only=True)[k] for k in ("patch_sets", "LAFs", "cam_idxs")),
        legacy,
        _use_new_zipfile_serialization=False,
    )
    old = load_amos(str(legacy))
    assert old.patches.shape == amos.patches.shape
    assert torch.equal(old.gather(sets, cols[:, :1]), want[:, :1])


def draws(sampler, seed, n=5):
    rng = np.random.default_rng(seed)
    sampler.start_epoch(rng)
    return [sampler.next(rng) for _ in range(n)]


@pytest.mark.parametrize("kind", ["views", "uniform", "pairs", "collisions"])
def test_samplers_are_reproducible_distinct_and_valid(tmp_path, kind):
    data = load_amos(amos_file(tmp_path / "c.pt", short_view=3, collisions=True))
    s = make_sampler(kind, data, 8, 2, views_per_batch=2)
    a, b = draws(s, 7), draws(s, 7)
    assert all(np.array_equal(x[0], y[0]) and np.array_equal(x[1], y[1]) for x, y in zip(a, b))
    assert any(not np.array_equal(x[0], y[0]) for x, y in zip(a, draws(s, 8)))
    for sets, cols in a:
        assert len(sets) == 8 and len(set(sets.tolist())) == 8  # distinct sets
        assert (data.index.at(sets, cols) >= 0).all()  # existing patches
        assert (cols[:, 0] != cols[:, 1]).all()  # two different images
        if kind in ("views", "pairs"):  # one image pair per view per batch
            for g in np.unique(data.groups[sets]):
                assert len({tuple(c) for c in cols[data.groups[sets] == g]}) == 1
        if kind in ("uniform", "pairs", "collisions"):
            assert len(np.unique(data.groups[sets])) <= 2  # 12 sets per view cover B = 8
        if kind == "collisions":
            assert not any(j in data.collisions[i] for i in sets for j in sets)


def test_views_sampler_streams_whole_views(amos):
    s = make_sampler("views", amos, 6, 2)
    order = np.concatenate([sets for sets, _ in draws(s, 1, n=8)])
    groups = amos.groups[order]
    assert (np.diff(groups) != 0).sum() == 3  # four views, each contiguous in the stream
    assert sorted(order.tolist()) == list(range(48))


def test_samplers_refuse_impossible_batches(amos, tmp_path):
    with pytest.raises(ConfigError, match="batch size 100 is larger than the 48 sets"):
        make_sampler("uniform", amos, 100, 2)
    with pytest.raises(ConfigError, match="no collision lists"):
        make_sampler("collisions", amos, 8, 2)
    s = make_sampler("uniform", amos, 8, 4)  # 4 positives: view 3 (3 images) is unusable
    sets, cols = draws(s, 0, 1)[0]
    assert cols.shape == (8, 4) and not (amos.groups[sets] == 3).any()


def test_mixture_modes(tmp_path):
    a = load_amos(amos_file(tmp_path / "a.pt", seed=1))
    b = load_amos(amos_file(tmp_path / "b.pt", seed=2))
    per_batch = Mixture([a, b], "uniform", "batch", 8, 2, 0, [3, 1], 400)
    rng = np.random.default_rng(0)
    picks = [per_batch.next(rng, k)[0][0] for k in range(400)]
    assert 0.68 < picks.count(0) / 400 < 0.82
    per_epoch = Mixture([a, b], "uniform", "epoch", 8, 2, 0, [3, 1], 100)
    assert [per_epoch.next(rng, k)[0][0] for k in range(100)] == [0] * 75 + [1] * 25
    in_batch = Mixture([a, b], "uniform", "in_batch", 10, 2, 0, [3, 1], 100)
    assert [len(s) for _, s, _ in in_batch.next(rng, 0)] == [8, 2] == split_batch(10, [3, 1])


def test_unaugmented_input_is_the_centre_window_at_32():
    p = torch.randint(0, 256, (3, 96, 96), dtype=torch.uint8)
    want = torch.nn.functional.avg_pool2d(p[:, None].float(), 2)[:, :, 8:40, 8:40]
    assert torch.allclose(to_input(p), want, atol=1e-3)


def test_augmentation_is_seeded_shares_flips_and_keeps_the_centre():
    g = lambda s: torch.Generator().manual_seed(s)  # noqa: E731
    dot = torch.zeros(4, 2, 96, 96, dtype=torch.uint8)
    dot[:, :, 44:52, 44:52] = 255  # a bright square at the centre
    a, b = prepare(dot, "amos", True, g(0)), prepare(dot, "amos", True, g(0))
    assert torch.equal(a, b) and not torch.equal(a, prepare(dot, "amos", True, g(1)))
    ys, xs = torch.meshgrid(torch.arange(32.0), torch.arange(32.0), indexing="ij")
    w = a[:, :, 0]
    cy = (w * ys).sum((-1, -2)) / w.sum((-1, -2))
    cx = (w * xs).sum((-1, -2)) / w.sum((-1, -2))
    # the random crop may move it by up to (64 - 51) / 2 px of 64, over the affine scale 0.8
    assert ((cy - 15.5).abs() < 5).all() and ((cx - 15.5).abs() < 5).all()
    # Brown: flips only, shared by the patches of a set
    arrow = torch.zeros(64, 2, 64, 64, dtype=torch.uint8)
    arrow[:, :, 5:20, 5:40] = 200
    out = prepare(arrow, "brown", True, g(3))
    assert torch.equal(out[:, 0], out[:, 1])
    assert len({tuple(o[0, 0].flatten()[::37].tolist()) for o in out}) == 4  # 4 flip states


def test_augmentation_strength_scales_the_geometry_down_to_flips_only():
    g = lambda s: torch.Generator().manual_seed(s)  # noqa: E731
    p = torch.randint(0, 256, (64, 2, 96, 96), dtype=torch.uint8)
    centre = prepare(p, "amos", False)
    flips_only = prepare(p, "amos", True, g(0), strength=0.0)
    # strength 0: each patch is its centre window, transposed / flipped (shared by the set)
    variants = lambda x: [x, x.flip(-1), x.transpose(-1, -2), x.transpose(-1, -2).flip(-1)]  # noqa: E731
    for i in range(64):
        assert any(torch.allclose(flips_only[i], v, atol=1e-3) for v in variants(centre[i]))
    # the geometric change grows with the strength
    diff = [
        (prepare(p, "amos", True, g(0), strength=s) - flips_only).abs().mean().item()
        for s in (0.3, 1.0)
    ]
    assert 0 < diff[0] < diff[1]


def _ncc(a, b):
    a, b = a - a.mean((-1, -2), keepdim=True), b - b.mean((-1, -2), keepdim=True)
    return (a * b).sum((-1, -2)) / (a.norm(dim=(-1, -2)) * b.norm(dim=(-1, -2)))


def test_photometric_augmentation_changes_tone_and_shading_per_patch_only():
    g = lambda s: torch.Generator().manual_seed(s)  # noqa: E731
    # a set of two identical copies of a smooth, textured patch
    yy, xx = torch.meshgrid(torch.arange(96.0), torch.arange(96.0), indexing="ij")
    base = 127 + 100 * torch.sin(xx / 7) * torch.cos(yy / 9)
    p = base.to(torch.uint8).expand(32, 2, 96, 96).contiguous()
    plain = prepare(p, "amos", True, g(0), strength=0.0)
    assert torch.equal(plain[:, 0], plain[:, 1])  # without it, copies stay copies
    out = prepare(p, "amos", True, g(0), strength=0.0, photometric=1.0)
    assert out.min() >= 0 and out.max() <= 255
    # the same geometry (flips shared), but each patch its own tone curve and ramp, which a
    # per-patch gain and offset (the network's input normalisation) does not undo
    ncc = _ncc(out[:, 0, 0], out[:, 1, 0])
    assert (ncc < 0.999).float().mean() > 0.9 and ncc.min() > 0.5
    assert (_ncc(out[:, 0, 0], plain[:, 0, 0]) > 0.5).all()
    # reproducible, and a milder strength changes less
    assert torch.equal(out, prepare(p, "amos", True, g(0), strength=0.0, photometric=1.0))
    mild = prepare(p, "amos", True, g(0), strength=0.0, photometric=0.2)
    assert _ncc(mild[:, 0, 0], mild[:, 1, 0]).mean() > ncc.mean()
    # evaluation input (no augmentation) ignores it
    assert torch.equal(prepare(p, "amos", False, photometric=1.0), prepare(p, "amos", False))


def test_schedules():
    cfg = TrainConfig(lr=2.0, schedule="linear")
    assert lr_at(cfg, 0, 100) == 2.0 and lr_at(cfg, 99, 100) == pytest.approx(0.02)
    one = TrainConfig(lr=3.0, schedule="onecycle", warmup=0.25)
    lrs = [lr_at(one, k, 100) for k in range(100)]
    assert max(lrs) == pytest.approx(3.0) and int(np.argmax(lrs)) == 24
    assert lrs[0] < 0.2 and lrs[-1] < 0.01 and all(np.diff(lrs[25:]) <= 0)


def test_pca_matches_sklearn_and_loads_into_kornia():
    from sklearn.decomposition import PCA

    torch.manual_seed(0)
    x = torch.randn(500, 16) @ torch.randn(16, 16)
    mean, comps = fit_pca(x, 4)
    ref = PCA(4).fit(x.numpy())
    assert np.allclose(mean.numpy(), ref.mean_, atol=1e-4)
    assert np.allclose(np.abs(comps.T.numpy() @ ref.components_.T), np.eye(4), atol=1e-3)
    KF = pytest.importorskip("kornia.feature")
    ours = HardNetPCA("HardNet8-512", 128).eval()
    ours.mean.normal_()
    theirs = KF.HardNet8(pretrained=False).eval()
    theirs.load_state_dict(ours.state_dict(), strict=True)
    patches = torch.rand(3, 1, 32, 32)
    assert torch.allclose(ours(patches), theirs(patches), atol=1e-5)


def _centroids(out):
    side = out.shape[-1]
    ys, xs = torch.meshgrid(torch.arange(float(side)), torch.arange(float(side)), indexing="ij")
    w = out[:, :, 0]
    return (
        torch.stack([(w * xs).sum((-1, -2)), (w * ys).sum((-1, -2))], -1)
        / w.sum((-1, -2))[..., None]
    )


def test_deregistration_shifts_each_image_of_a_set_on_its_own():
    """The thesis' registration study: every patch moved by exactly `deregister` pixels of
    the stored patch (half that at the 32-px input), each in its own direction."""
    dot = torch.zeros(6, 3, 96, 96, dtype=torch.uint8)
    dot[:, :, 40:56, 40:56] = 255
    g = torch.Generator().manual_seed(0)
    centre = _centroids(prepare(dot, "amos", False))
    moved = _centroids(prepare(dot, "amos", False, g, deregister=6.0))
    step = (moved - centre).norm(dim=-1)
    assert torch.allclose(step, torch.full_like(step, 3.0), atol=0.05)
    assert (moved[:, 0] - moved[:, 1]).norm(dim=-1).min() > 0.1  # not the set's shift alike
    with pytest.raises(ValueError, match="Generator"):
        prepare(dot, "amos", False, deregister=1.0)


def test_larger_inputs_see_the_same_window_at_their_side():
    """Table "isize": a 64-px input is the 64-px centre window of an AMOS patch, unreduced;
    a 48-px one the same window resampled."""
    p = torch.randint(0, 256, (3, 96, 96), dtype=torch.uint8)
    assert torch.allclose(to_input(p, side=64), p[:, None, 16:80, 16:80].float(), atol=0.1)
    dot = torch.zeros(1, 1, 96, 96, dtype=torch.uint8)
    dot[..., 30:40, 50:60] = 255  # off-centre: the same place in every input size
    for side in (32, 48, 64):
        c = (_centroids(prepare(dot, "amos", False, side=side))[0, 0] + 0.5) / side
        assert torch.allclose(c, torch.tensor([(55 - 16) / 64, (35 - 16) / 64]), atol=0.005)


def test_rgb_patch_sets_train_mix_with_grey_and_score_grey_models(tmp_path):
    """Table "modality": an RGB file trains the learned-colour model beside a grey Brown set
    (grey repeated into three channels); a grey model scores an RGB test file as its
    luminance, and an RGB model scores a grey file."""
    from pipeline.patchsets.file import load_patches, luminance
    from trainer.augment import to_channels
    from trainer.evaluate import amos_test, model_describer
    from trainer.models import HardNetFamily
    from trainer.train import train

    rgb = amos_file(tmp_path / "rgb.pt", n_views=2, sets_per_view=6, n_imgs=3, channels=3)
    data = load_amos(rgb)
    assert data.channels == 3
    sets, cols = np.array([0, 7]), np.array([[0, 1], [2, 0]])
    got = data.gather(sets, cols)
    assert got.shape == (2, 2, 3, 96, 96)
    x = prepare(got, "amos", False)
    assert x.shape == (2, 2, 3, 32, 32)
    # the unaugmented input is linear in the patch: grey of the input = input of the grey
    grey_in = prepare(torch.from_numpy(luminance(got.numpy())), "amos", False)
    assert (to_channels(x, 1) - grey_in).abs().max() <= 0.51

    grey_file = str(tmp_path / "grey.pt")
    raw = load_patches(rgb)
    save_patches(
        grey_file,
        luminance(raw["patch_sets"].numpy())[:, :, None],
        raw["LAFs"].numpy(),
        raw["cam_idxs"].numpy(),
        raw["view_names"],
        raw["patches_mask"].numpy(),
    )
    torch.manual_seed(0)
    grey_model = HardNetFamily("HardNet").eval()
    describe = model_describer(grey_model)
    assert amos_test(rgb, describe) == pytest.approx(amos_test(grey_file, describe), abs=0.02)
    # an RGB model reads a grey file as that grey in all three channels
    rgb_model = HardNetFamily("HardNet8-rgb-learned").eval()
    copied = str(tmp_path / "copied.pt")
    save_patches(
        copied,
        np.repeat(luminance(raw["patch_sets"].numpy())[:, :, None], 3, axis=2),
        raw["LAFs"].numpy(),
        raw["cam_idxs"].numpy(),
        raw["view_names"],
        raw["patches_mask"].numpy(),
    )
    on_rgb = model_describer(rgb_model)
    assert amos_test(grey_file, on_rgb) == pytest.approx(amos_test(copied, on_rgb), abs=1e-9)

    brown = str(tmp_path / "b.pt")
    p = np.random.default_rng(0).integers(0, 255, (40, 64, 64), dtype=np.uint8)
    save_brown(brown, p, np.repeat(np.arange(20), 2), np.array([[0, 1, 1], [0, 2, 0]]))
    cfg = TrainConfig(
        datasets=(DatasetSpec(rgb), DatasetSpec(brown, kind="brown")),
        model="HardNet8-rgb-learned",
        batch_size=4,
        pairs_per_epoch=8,
        epochs=1,
        sampler="uniform",
        threads=1,
        log_every=1,
        sift_baseline=False,
        test=(rgb,),
    )
    status = train(cfg, str(tmp_path / "run"))
    assert status["state"] == "done"
    log = (tmp_path / "run" / "train.log").read_text()
    assert "rgb.pt: 12 sets, RGB" in log and "grey data is repeated into 3 channels" in log
