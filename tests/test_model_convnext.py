"""ConvNeXt-T + UperNet feature network: shapes, torchvision-compatible encoder keys, weight loading, gradients."""

import copy

import pytest
import torch

from geoloc.model.convnext_upernet import ConvNeXtUperNet, load_convnext_tiny_weights

DEPTHS = (3, 3, 9, 3)
WIDTHS = (96, 192, 384, 768)


def expected_features_shapes() -> dict[str, tuple[int, ...]]:
    """torchvision ``convnext_tiny().features`` state dict keys and shapes, written out from the architecture."""
    shapes: dict[str, tuple[int, ...]] = {
        "features.0.0.weight": (96, 3, 4, 4),
        "features.0.0.bias": (96,),
        "features.0.1.weight": (96,),
        "features.0.1.bias": (96,),
    }
    for s, (depth, c) in enumerate(zip(DEPTHS, WIDTHS, strict=True)):
        stage = 1 + 2 * s
        for b in range(depth):
            p = f"features.{stage}.{b}."
            shapes[p + "layer_scale"] = (c, 1, 1)
            shapes[p + "block.0.weight"] = (c, 1, 7, 7)
            shapes[p + "block.0.bias"] = (c,)
            shapes[p + "block.2.weight"] = (c,)
            shapes[p + "block.2.bias"] = (c,)
            shapes[p + "block.3.weight"] = (4 * c, c)
            shapes[p + "block.3.bias"] = (4 * c,)
            shapes[p + "block.5.weight"] = (c, 4 * c)
            shapes[p + "block.5.bias"] = (c,)
        if s + 1 < len(DEPTHS):
            p = f"features.{stage + 1}."
            shapes[p + "0.weight"] = (c,)
            shapes[p + "0.bias"] = (c,)
            shapes[p + "1.weight"] = (WIDTHS[s + 1], c, 2, 2)
            shapes[p + "1.bias"] = (WIDTHS[s + 1],)
    return shapes


@pytest.fixture(scope="module")
def small_model() -> ConvNeXtUperNet:
    torch.manual_seed(0)
    return ConvNeXtUperNet(feature_dim=8, decoder_channels=16).eval()


def torchvision_state_dict(model: ConvNeXtUperNet) -> dict[str, torch.Tensor]:
    """The encoder's weights in the layout of torchvision's full-model checkpoint (features.* + classifier.*)."""
    state = {k: v.clone() for k, v in model.encoder.state_dict().items()}
    state["classifier.0.weight"] = torch.ones(768)
    state["classifier.0.bias"] = torch.zeros(768)
    state["classifier.2.weight"] = torch.zeros(1000, 768)
    state["classifier.2.bias"] = torch.zeros(1000)
    return state


@pytest.mark.parametrize(("b", "h", "w"), [(1, 64, 96), (2, 50, 77)])
def test_output_shape_matches_input(small_model, b, h, w):
    with torch.no_grad():
        out = small_model(torch.rand(b, 3, h, w))
    assert out.shape == (b, 8, h, w)
    assert torch.isfinite(out).all()


def test_default_is_full_size():
    model = ConvNeXtUperNet()
    assert model.feature_dim == 32 and model.head.out_channels == 32
    assert model.decoder.out_channels == 512 and model.head.in_channels == 512
    assert model.encoder.features[7][2].stochastic_depth.p == pytest.approx(0.1)
    assert not any(isinstance(m, torch.nn.modules.batchnorm._BatchNorm) for m in model.modules())
    assert not any(isinstance(m, torch.nn.BatchNorm2d) for m in model.modules())


def test_encoder_keys_match_torchvision_layout(small_model):
    expected = expected_features_shapes()
    got = {k: tuple(v.shape) for k, v in small_model.encoder.state_dict().items()}
    assert list(got) == list(expected)
    assert got == expected
    assert sum(DEPTHS) == 18 and len(expected) == 4 + 18 * 9 + 3 * 4
    # torchvision: 28,589,128 parameters, of which the classifier (LayerNorm2d(768) + Linear(768, 1000)) 770,536
    assert sum(v.numel() for v in small_model.encoder.state_dict().values()) == 28_589_128 - 770_536
    # the normalisation constants are not part of the state dict
    assert all(k.split(".")[0] in ("encoder", "decoder", "head") for k in small_model.state_dict())


def test_encoder_keys_match_real_torchvision(small_model):
    models = pytest.importorskip("torchvision.models")
    tv = models.convnext_tiny(weights=None).eval()
    tv_shapes = {f"features.{k}": tuple(v.shape) for k, v in tv.features.state_dict().items()}
    got = {k: tuple(v.shape) for k, v in small_model.encoder.state_dict().items()}
    assert got == tv_shapes
    model = copy.deepcopy(small_model)
    model.encoder.features.load_state_dict(tv.features.state_dict())
    x = torch.randn(1, 3, 64, 64)
    with torch.no_grad():
        assert torch.allclose(model.encoder(x)[-1], tv.features(x), atol=1e-5)


def test_round_trip_through_torchvision_checkpoint(tmp_path, small_model):
    path = tmp_path / "convnext_tiny-983f1562.pth"
    torch.save(torchvision_state_dict(small_model), path)
    fresh = copy.deepcopy(small_model)
    with torch.no_grad():
        for p in fresh.encoder.parameters():
            p.mul_(0.5)
    x = torch.rand(1, 3, 64, 96)
    with torch.no_grad():
        before = fresh(x)
        load_convnext_tiny_weights(fresh, path)
        after, ref = fresh(x), small_model(x)
    assert not torch.allclose(before, ref)
    assert torch.equal(after, ref)


def test_missing_file_raises(tmp_path, small_model):
    path = tmp_path / "nowhere" / "convnext_tiny-983f1562.pth"
    with pytest.raises(FileNotFoundError, match="convnext_tiny-983f1562.pth"):
        load_convnext_tiny_weights(small_model, path)
    with pytest.raises(FileNotFoundError, match=str(path.parent)):
        load_convnext_tiny_weights(small_model, str(path))


def test_wrong_state_dict_raises(tmp_path, small_model):
    before = small_model.encoder.features[0][0].weight.detach().clone()

    wrong = tmp_path / "resnet.pth"
    torch.save({"conv1.weight": torch.zeros(64, 3, 7, 7), "fc.weight": torch.zeros(1000, 512)}, wrong)
    with pytest.raises(ValueError, match=r"missing keys \[features\.0\.0\.weight"):
        load_convnext_tiny_weights(small_model, wrong)

    # every key mis-shaped (keeps the file small), one missing, one unexpected; nested under "state_dict"
    state = {k: torch.zeros(1) for k in expected_features_shapes()}
    del state["features.7.2.layer_scale"]
    state["features.8.weight"] = torch.zeros(3)
    state["classifier.2.weight"] = torch.zeros(1)
    bad = tmp_path / "bad.pth"
    torch.save({"state_dict": state, "epoch": 3}, bad)
    with pytest.raises(ValueError, match="not a torchvision convnext_tiny state dict") as err:
        load_convnext_tiny_weights(small_model, bad)
    msg = str(err.value)
    assert "features.7.2.layer_scale" in msg and "features.8.weight" in msg and "features.0.0.weight" in msg
    assert "classifier" not in msg

    garbage = tmp_path / "garbage.pth"
    garbage.write_bytes(b"not a checkpoint")
    with pytest.raises(ValueError, match="garbage.pth"):
        load_convnext_tiny_weights(small_model, garbage)
    assert torch.equal(small_model.encoder.features[0][0].weight, before)


def test_backward_reaches_stem_and_parameter_groups():
    torch.manual_seed(0)
    model = ConvNeXtUperNet(feature_dim=4, decoder_channels=16).train()
    out = model(torch.rand(1, 3, 32, 48))
    (out**2).mean().backward()
    stem = model.encoder.features[0][0].weight
    assert stem.grad is not None and stem.grad.abs().sum() > 0
    assert all(p.grad is not None for p in model.parameters())

    groups = model.encoder_layer_groups()
    assert len(groups) == 5
    ids = [id(p) for g in groups for p in g]
    assert len(ids) == len(set(ids))
    assert set(ids) == {id(p) for p in model.encoder.parameters()}
    assert groups[0][0] is stem
    assert any(p is model.encoder.features[2][1].weight for p in groups[2])
    decoder = {id(p) for p in model.decoder_parameters()}
    assert not decoder & set(ids)
    assert decoder | set(ids) == {id(p) for p in model.parameters()}
