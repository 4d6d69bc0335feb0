"""ScoreNet shapes, parameter count, checkpoint round trip and bad checkpoints."""

import pytest
import torch

from l2s_mj.errors import L2SError
from l2s_mj.scorenet import (
    CheckpointMeta,
    NetConfig,
    ScoreNet,
    check_input_layout,
    load_checkpoint,
    make_input_layout,
    save_checkpoint,
)


def expected_parameter_count(config: NetConfig) -> int:
    count, channels = 0, config.in_channels
    for _ in range(config.blocks * config.units):
        out = channels + config.features
        count += 27 * channels * out + 2 * out  # conv (no bias, BatchNorm follows) + BatchNorm affine
        channels = out
    width = channels * (config.grid[0] // 4) * (config.grid[1] // 4) * (config.grid[2] // 4)
    for hidden in (*config.hidden, 1):
        count += width * hidden + hidden
        width = hidden
    return count


def test_paper_network_shapes_and_parameter_count():
    model = ScoreNet()
    assert model.config.conv_channels == 6 + 2 * 4 * 8
    assert model.config.flat_size == 70 * 2 * 4 * 4
    assert model.parameter_count() == expected_parameter_count(model.config) == 672705
    features = model.features(torch.zeros(3, 6, 8, 16, 16))
    assert features.shape == (3, 70, 2, 4, 4)
    assert model(torch.randn(3, 6, 8, 16, 16)).shape == (3,)
    with pytest.raises(L2SError, match="expected input"):
        model(torch.zeros(3, 6, 16, 16, 8))


def test_configurable_variant():
    config = NetConfig(blocks=1, units=2, features=4, hidden=(16,), grid=(4, 8, 8))
    model = ScoreNet(config)
    assert model(torch.randn(2, 6, 4, 8, 8)).shape == (2,)
    with pytest.raises(L2SError, match="divisible"):
        NetConfig(grid=(6, 16, 16), blocks=2)


def test_checkpoint_round_trip(tmp_path):
    torch.manual_seed(0)
    model = ScoreNet().eval()
    layout = make_input_layout(3, (8, 16, 16), 0.4)
    meta = CheckpointMeta(target_mean=1.5, target_std=2.0, input_layout=layout, manifest_hash="abc", code_version="v")
    path = tmp_path / "model.pt"
    save_checkpoint(path, model, meta)
    loaded, loaded_meta = load_checkpoint(path)
    assert not loaded.training
    assert loaded_meta.to_dict() == meta.to_dict()
    x = torch.randn(4, 6, 8, 16, 16)
    with torch.no_grad():
        torch.testing.assert_close(loaded(x), model(x))
    check_input_layout(loaded_meta, make_input_layout(3, [8, 16, 16], 0.4))
    with pytest.raises(L2SError, match="voxel_size"):
        check_input_layout(loaded_meta, make_input_layout(3, (8, 16, 16), 0.2))
    with pytest.raises(L2SError, match="grid"):
        check_input_layout(loaded_meta, make_input_layout(3, (16, 16, 16), 0.4))


def test_bad_checkpoints(tmp_path):
    path = tmp_path / "model.pt"
    save_checkpoint(path, ScoreNet(), CheckpointMeta())
    data = path.read_bytes()
    truncated = tmp_path / "truncated.pt"
    truncated.write_bytes(data[: len(data) // 2])
    with pytest.raises(L2SError, match="truncated"):
        load_checkpoint(truncated)
    with pytest.raises(L2SError, match="no such file"):
        load_checkpoint(tmp_path / "missing.pt")
    foreign = tmp_path / "foreign.pt"
    torch.save({"weights": torch.zeros(3)}, foreign)
    with pytest.raises(L2SError, match="not an l2s"):
        load_checkpoint(foreign)
    other = tmp_path / "other.pt"
    payload = torch.load(path, weights_only=True)
    payload["meta"]["net"]["features"] = 4
    torch.save(payload, other)
    with pytest.raises(L2SError, match="architecture"):
        load_checkpoint(other)


def test_layout_extra_fields_compared_where_both_have_them():
    from l2s_mj.mapping import MultiScaleConfig
    from l2s_mj.scorenet import multiscale_layout

    meta = CheckpointMeta(input_layout=multiscale_layout(MultiScaleConfig(), 0.4))
    assert meta.input_layout["grid"] == [8, 16, 16]
    check_input_layout(meta, make_input_layout(3, (8, 16, 16), 0.4))
    with pytest.raises(L2SError, match="forward_shift"):
        check_input_layout(meta, make_input_layout(3, (8, 16, 16), 0.4, forward_shift=0.375))
    with pytest.raises(L2SError, match="missing from the checkpoint"):
        check_input_layout(CheckpointMeta(), make_input_layout(3, (8, 16, 16), 0.4))


def test_folded_batchnorm_gives_the_same_scores():
    torch.manual_seed(1)
    model = ScoreNet()
    model.train()
    with torch.no_grad():
        for _ in range(3):
            model(torch.rand(8, 6, 8, 16, 16))  # moves the BatchNorm running statistics
    model.eval()
    x = torch.rand(5, 6, 8, 16, 16)
    with torch.no_grad():
        torch.testing.assert_close(model.folded()(x), model(x), rtol=1e-4, atol=1e-5)
    assert model.folded().parameter_count() < model.parameter_count()


def test_default_inference_precision_is_bfloat16_only_on_a_cpu_with_it(monkeypatch):
    from l2s_mj.utilities import learned

    monkeypatch.setattr(learned, "cpu_supports_bfloat16", lambda: True)
    assert learned.LearnedUtility().inference_dtype == "bfloat16"
    assert learned.LearnedUtility(inference_dtype="float32").inference_dtype == "float32"
    assert learned.resolve_inference_dtype(None, "cuda") == "float32"
    monkeypatch.setattr(learned, "cpu_supports_bfloat16", lambda: False)
    assert learned.LearnedUtility().inference_dtype == "float32"
    assert learned.resolve_inference_dtype("auto") == "float32"
    with pytest.raises(L2SError, match="no native bfloat16"):
        learned.LearnedUtility(inference_dtype="bfloat16")
    with pytest.raises(L2SError, match=r"'fp16': unknown \(choose from auto, float32, bfloat16\)"):
        learned.LearnedUtility(inference_dtype="fp16")