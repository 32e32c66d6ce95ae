import json
import subprocess
import sys

import pytest
import torch
from safetensors.torch import load_file, save_file

from m2da import retune
from m2da.checkpoint import RECONFIGURED_KEY, CheckpointError, digest, load, read_metadata, reconfigure, save
from m2da.config import CONFIG_KEY


def test_round_trip_gives_identical_outputs(tiny_model, tmp_path):
    path = save(tmp_path / "ckpt.safetensors", tiny_model, extra={"epoch": "3"})
    model, cfg = load(path)
    assert cfg == tiny_model.cfg and read_metadata(path)["epoch"] == "3"
    x = tiny_model.example_inputs(1)
    tiny_model.eval(), model.eval()
    with torch.no_grad():
        a, b = tiny_model(x), model(x)
    for key in a:
        assert torch.equal(a[key], b[key]), key
    assert len(digest(path)) == 64


def test_mismatched_config_is_refused_with_the_field_named(tiny_model, tmp_path):
    path = save(tmp_path / "ckpt.safetensors", tiny_model)
    other = tiny_model.cfg.replace(transformer={"encoder_layers": 2}, heads={"gru_hidden": 32})
    with pytest.raises(CheckpointError) as err:
        load(path, expect=other)
    assert "transformer.encoder_layers: checkpoint 1 != expected 2" in str(err.value)
    assert "heads.gru_hidden: checkpoint 64 != expected 32" in str(err.value)


def test_weights_that_do_not_fit_are_refused(tiny_model, tmp_path):
    path = save(tmp_path / "ckpt.safetensors", tiny_model)
    state = load_file(str(path))
    state["traffic_head.linear.weight"] = torch.zeros(5, 32)
    del state["object_head.mlp.0.bias"]
    save_file(state, str(path), metadata=read_metadata(path))
    with pytest.raises(CheckpointError, match=r"missing \['object_head.mlp.0.bias'\].*wrong shape "
                                              r"\['traffic_head.linear.weight'\]"):
        load(path)


def test_unreadable_files_are_refused(tmp_path):
    with pytest.raises(CheckpointError, match="no such file"):
        load(tmp_path / "absent.safetensors")
    junk = tmp_path / "junk.safetensors"
    junk.write_bytes(b"\x00" * 64)
    with pytest.raises(CheckpointError, match="not a safetensors file"):
        load(junk)
    from safetensors.torch import save_file
    plain = tmp_path / "plain.safetensors"
    save_file({"w": torch.zeros(1)}, str(plain))
    with pytest.raises(CheckpointError, match="no 'm2da_config'"):
        load(plain)


def test_int8_weights_are_a_quarter_of_the_size_and_close(tiny_model, tmp_path):
    full = save(tmp_path / "fp32.safetensors", tiny_model)
    small = save(tmp_path / "int8.safetensors", tiny_model, weights="int8")
    assert small.stat().st_size < 0.3 * full.stat().st_size
    assert read_metadata(small)["m2da_weights"] == "int8"
    model, _ = load(small)
    for name, p in model.state_dict().items():
        ref = tiny_model.state_dict()[name]
        assert p.dtype == ref.dtype, name
        if p.is_floating_point() and p.dim() >= 2 and p.numel() >= 4096:
            step = ref.abs().amax(dim=tuple(range(1, p.dim())), keepdim=True) / 127
            assert ((p - ref).abs() <= step / 2 + 1e-7).all(), name  # at most half a step per weight
        else:
            assert torch.equal(p, ref), name
    x = tiny_model.example_inputs(1)
    tiny_model.eval(), model.eval()
    with torch.no_grad():
        a, b = tiny_model(x), model(x)
    assert (a["waypoints"] - b["waypoints"]).abs().max() < 0.05


def test_unknown_weight_storage_is_named(tiny_model, tmp_path):
    with pytest.raises(CheckpointError, match="weights='fp4'"):
        save(tmp_path / "x.safetensors", tiny_model, weights="fp4")



def test_reconfigure_changes_only_the_named_runtime_settings_and_keeps_the_weights(tiny_model, tmp_path):
    path = save(tmp_path / "ckpt.safetensors", tiny_model, extra={"epoch": "3"}, weights="int8")
    stored = json.loads(read_metadata(path)[CONFIG_KEY])
    del stored["controller"]["commit_after"]  # a field the code gained after the checkpoint was written
    save_file(load_file(str(path)), str(path), metadata={**read_metadata(path), CONFIG_KEY: json.dumps(stored)})
    out = reconfigure(path, tmp_path / "tuned.safetensors", "controller.light_stop_distance=6.5")
    assert load(out)[1] == tiny_model.cfg.replace(controller={"light_stop_distance": 6.5})
    assert "commit_after" not in json.loads(read_metadata(out)[CONFIG_KEY])["controller"]  # today's default
    a, b = load_file(str(path)), load_file(str(out))
    assert a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)
    assert read_metadata(out)["epoch"] == "3" and digest(out) != digest(path)
    tuned = digest(out)
    reconfigure(out, out, "tracker.max_age=3")  # in place, and a second change
    assert load(out)[1].tracker.max_age == 3.0
    assert json.loads(read_metadata(out)[RECONFIGURED_KEY]) == [
        {"from": digest(path), "settings": ["controller.light_stop_distance=6.5"]},
        {"from": tuned, "settings": ["tracker.max_age=3"]}]


def test_the_same_change_of_the_same_file_gives_the_same_digest(tiny_model, tmp_path):
    """safetensors orders its header by hash, which changes from process to process."""
    path = save(tmp_path / "a.safetensors", tiny_model, extra={f"key{i}": str(i) for i in range(20)})
    code = ("import sys; from m2da.checkpoint import digest, reconfigure; "
            "print(digest(reconfigure(sys.argv[1], sys.argv[2], 'tracker.max_age=0.5')))")
    digests = {subprocess.run([sys.executable, "-c", code, str(path), str(tmp_path / f"{i}.safetensors")],
                              capture_output=True, text=True, check=True).stdout for i in range(3)}
    assert len(digests) == 1
    assert load(tmp_path / "0.safetensors")[1].tracker.max_age == 0.5


@pytest.mark.parametrize("setting, message", [
    ("transformer.encoder_layers=2", r"only \['tracker', 'controller'\] can change without retraining, not 'tr"),
    ("controller.no_such=1", r"setting 'controller.no_such=1': expected SECTION.FIELD=VALUE"),
    ("controller.light_stop_distance=-1", r"controller.light_stop_distance=-1"),
])
def test_reconfigure_refuses_what_would_not_run_and_writes_nothing(tiny_checkpoint, tmp_path, setting, message):
    out = tmp_path / "tuned.safetensors"
    with pytest.raises(CheckpointError, match=message):
        reconfigure(tiny_checkpoint, out, setting)
    assert not out.exists()


def test_retune_prints_the_new_digest_and_names_a_bad_setting(tiny_checkpoint, tmp_path, capsys):
    out = tmp_path / "tuned.safetensors"
    assert retune.main([str(tiny_checkpoint), "--set", "controller.stop_decel=2.5", "--out", str(out)]) == 0
    assert f"digest {digest(out)[:12]}, from {digest(tiny_checkpoint)[:12]} with controller.stop_decel=2.5" \
        in capsys.readouterr().out
    assert retune.main([str(tiny_checkpoint), "--set", "heads.gru_hidden=8", "--out", str(out)]) == 2
    assert "not 'heads'" in capsys.readouterr().err
    nowhere = tmp_path / "no_such_folder" / "tuned.safetensors"
    assert retune.main([str(tiny_checkpoint), "--set", "controller.stop_decel=2.5", "--out", str(nowhere)]) == 2
    assert f"cannot write {str(nowhere)!r}" in capsys.readouterr().err
