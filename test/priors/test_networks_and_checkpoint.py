import argparse
import os
import re
import tempfile
from pathlib import Path

import numpy as np
import pytest
import torch

from sginit_ros.priors.api import Priors
from sginit_ros.priors.checkpoint import PriorsMeta, import_monodepth2, import_sc_depth, load_checkpoint, new_checkpoint
from sginit_ros.priors.resnet import ResNet18
from sginit_ros.priors.state_file import PriorsError, read_state_file

SIZE = (64, 96)


@pytest.fixture(scope="module")
def checkpoint():
    torch.manual_seed(1)
    ckpt = new_checkpoint(PriorsMeta(height=SIZE[0], width=SIZE[1]))
    for net in (ckpt.depth_net, ckpt.pose_net):  # make BN statistics non-trivial
        net.train()
        with torch.no_grad():
            net.encoder(torch.rand(2, 3 * net.encoder.in_images, *SIZE))
        net.eval()
    return ckpt


def _outputs(ckpt, images):
    with torch.no_grad():
        disp = ckpt.depth_net.eval()(images[:1])[0]
        pose = ckpt.pose_net.eval()(images[:1], images[1:2])
    return disp, pose


def test_resnet18_has_torchvision_parameter_names():
    keys = set(ResNet18().state_dict())
    for k in ("conv1.weight", "bn1.running_mean", "layer1.0.conv1.weight", "layer2.0.downsample.0.weight",
              "layer4.1.bn2.bias", "fc.weight"):
        assert k in keys
    assert sum(p.numel() for p in ResNet18().parameters()) == 11689512  # torchvision's resnet18


def test_imagenet_file_loads_and_pose_first_layer_is_repeated(tmp_path):
    state = ResNet18().state_dict()
    path = tmp_path / "resnet18.pth"
    torch.save(state, path)
    ckpt = new_checkpoint(PriorsMeta())
    ckpt.depth_net.encoder.load_imagenet(path)
    ckpt.pose_net.encoder.load_imagenet(path)
    assert torch.equal(ckpt.depth_net.encoder.encoder.conv1.weight, state["conv1.weight"])
    w6 = ckpt.pose_net.encoder.encoder.conv1.weight
    assert w6.shape[1] == 6 and torch.allclose(w6[:, 3:], state["conv1.weight"] / 2)


def test_checkpoint_round_trip_full_and_half(checkpoint, tmp_path):
    images = torch.rand(2, 3, *SIZE)
    ref_disp, ref_pose = _outputs(checkpoint, images)
    for half in (False, True):
        path = tmp_path / f"p{half}.pt"
        checkpoint.save(path, half=half)
        loaded = load_checkpoint(path)
        assert (loaded.meta.height, loaded.meta.width) == SIZE
        disp, pose = _outputs(loaded, images)
        tol = 2e-2 if half else 1e-6
        assert torch.allclose(disp, ref_disp, atol=tol) and torch.allclose(pose, ref_pose, atol=tol)


def test_translation_scale_gains_translation_only_and_survives_the_checkpoint(checkpoint, tmp_path):
    images = torch.rand(2, 3, *SIZE)
    _, released = _outputs(checkpoint, images)
    scaled = new_checkpoint(PriorsMeta(height=SIZE[0], width=SIZE[1], translation_scale=1.0))
    scaled.pose_net.load_state_dict(checkpoint.pose_net.state_dict())
    scaled.depth_net.load_state_dict(checkpoint.depth_net.state_dict())
    scaled.save(tmp_path / "t.pt")
    loaded = load_checkpoint(tmp_path / "t.pt")
    assert loaded.meta.translation_scale == 1.0
    _, pose = _outputs(loaded, images)
    assert torch.allclose(pose[:, :3, :3], released[:, :3, :3], atol=1e-6)
    assert torch.allclose(pose[:, :3, 3], 100 * released[:, :3, 3], rtol=1e-4, atol=1e-7)
    assert released[:, :3, 3].abs().max() > 1e-5  # the comparison is not between zeros


def test_priors_api_shapes_and_chain(checkpoint, tmp_path):
    path = tmp_path / "p.pt"
    checkpoint.save(path)
    priors = Priors.from_file(path)
    frames = [np.random.default_rng(i).integers(0, 255, (48, 80, 3), dtype=np.uint8) for i in range(4)]
    inv = priors.inv_depth(frames)
    assert inv.shape == (4, 1, 48, 80) and bool((inv > 0).all())
    assert float(inv.max()) <= 1 / checkpoint.meta.min_depth + 1e-4
    T_ab = priors.relative_pose(frames[0], frames[1])[0].numpy()
    T_ba = priors.relative_pose(frames[1], frames[0])[0].numpy()
    assert T_ab.shape == (4, 4) and np.allclose(T_ab[:3, :3] @ T_ab[:3, :3].T, np.eye(3), atol=1e-5)
    assert not np.allclose(T_ab, T_ba)
    chain = priors.chain(frames)
    assert chain.shape == (4, 4, 4) and np.allclose(chain[0], np.eye(4))
    step = [priors.relative_pose(frames[k], frames[k + 1])[0].numpy() for k in range(3)]
    assert np.allclose(chain[3], chain[0] @ step[0] @ step[1] @ step[2], atol=1e-5)


def test_bf16_priors_match_fp32_and_leave_the_checkpoint_fp32(checkpoint):
    from sginit_ros.cpu_info import cpu_has_native_bf16
    from sginit_ros.priors.api import resolve_precision

    frames = [np.random.default_rng(i).integers(0, 255, (48, 80, 3), dtype=np.uint8) for i in range(2)]
    fp32, bf16 = Priors(checkpoint, precision="fp32"), Priors(checkpoint, precision="bf16")
    assert bf16.dtype == torch.bfloat16 and next(bf16.depth_net.parameters()).dtype == torch.bfloat16
    assert all(p.dtype == torch.float32 for p in checkpoint.depth_net.parameters())
    assert all(p.dtype == torch.float32 for p in checkpoint.pose_net.parameters())
    a, b = fp32.inv_depth(frames), bf16.inv_depth(frames)
    assert b.dtype == torch.float32 and float(((a - b).abs() / a).median()) < 0.02
    Ta, Tb = fp32.relative_pose(frames[0], frames[1])[0], bf16.relative_pose(frames[0], frames[1])[0]
    assert Tb.dtype == torch.float64 and torch.allclose(Tb[:3, :3] @ Tb[:3, :3].T, torch.eye(3, dtype=torch.float64))
    assert float(torch.linalg.norm(Ta[:3, 3] - Tb[:3, 3])) < 0.05 * float(torch.linalg.norm(Ta[:3, 3]))
    assert resolve_precision("auto", torch.device("cuda")) == torch.float32
    native = cpu_has_native_bf16()
    assert resolve_precision("auto", torch.device("cpu")) == (torch.bfloat16 if native else torch.float32)
    with pytest.raises(PriorsError, match="precision"):
        Priors(checkpoint, precision="fp16")


def test_the_native_bf16_check_can_be_forced_either_way(monkeypatch):
    from sginit_ros.cpu_info import NATIVE_BF16_ENV, cpu_has_native_bf16
    from sginit_ros.priors.api import resolve_precision

    for value, native, dtype in (("0", False, torch.float32), ("1", True, torch.bfloat16)):
        monkeypatch.setenv(NATIVE_BF16_ENV, value)
        assert cpu_has_native_bf16() is native
        assert resolve_precision("auto", torch.device("cpu")) == dtype
        assert resolve_precision("fp32", torch.device("cpu")) == torch.float32  # an explicit choice stands
    monkeypatch.setenv(NATIVE_BF16_ENV, "yes")
    with pytest.raises(ValueError, match=NATIVE_BF16_ENV):
        cpu_has_native_bf16()


def test_priors_run_channels_last_copies_with_the_checkpoints_outputs(checkpoint):
    """Priors converts copies of the networks to channels-last (faster convolutions): the same
    numbers as the checkpoint's own networks, and the checkpoint keeps its layout."""
    frames = torch.rand(2, 3, *SIZE)
    priors = Priors(checkpoint, precision="fp32")
    for net in (priors.depth_net, priors.pose_net):
        assert net.encoder.encoder.conv1.weight.is_contiguous(memory_format=torch.channels_last)
    assert checkpoint.depth_net.encoder.encoder.conv1.weight.is_contiguous()
    assert not checkpoint.depth_net.encoder.encoder.conv1.weight.is_contiguous(memory_format=torch.channels_last)
    with torch.no_grad():
        sig = checkpoint.depth_net.eval()(frames[:1])[0]
        vec = checkpoint.pose_net.eval().vector(frames[:1], frames[1:])
    inv = priors.inv_depth(frames[:1])
    lo, hi = 1 / checkpoint.meta.max_depth, 1 / checkpoint.meta.min_depth
    assert torch.allclose(inv, lo + (hi - lo) * sig, rtol=1e-4, atol=1e-6)
    with torch.inference_mode():
        assert torch.allclose(priors.runner.pose_vector(frames[:1], frames[1:]), vec, rtol=1e-4, atol=1e-6)
    plain = Priors(checkpoint, precision="fp32", channels_last=False)  # (bench/priors_speed.py's baseline)
    assert plain.depth_net.encoder.encoder.conv1.weight.is_contiguous()
    assert torch.allclose(plain.inv_depth(frames[:1]), inv, rtol=1e-4, atol=1e-6)


def test_onnx_runtime_gives_the_checkpoints_outputs(checkpoint, monkeypatch, tmp_path):
    """The ONNX graphs are exported from the loaded networks: the same inverse depth and pose
    as torch's fp32 to float rounding, for single frames and batches."""
    frames = torch.rand(3, 3, *SIZE)
    torch_priors = Priors(checkpoint, precision="fp32")
    onnx_priors = Priors(checkpoint, precision="fp32", runtime="onnxruntime")
    assert (torch_priors.runtime, onnx_priors.runtime) == ("torch", "onnxruntime")
    for images in (frames[:1], frames):
        a, b = torch_priors.inv_depth(images), onnx_priors.inv_depth(images)
        assert a.shape == b.shape and float(((a - b).abs() / a).max()) < 1e-4
    Ta, Tb = torch_priors.relative_pose(frames[:2], frames[1:]), onnx_priors.relative_pose(frames[:2], frames[1:])
    assert Tb.dtype == torch.float64 and torch.allclose(Ta, Tb, atol=1e-5)
    # each session holds the weights once: not also the serialized graph it was built from (onnxruntime's
    # Python session keeps such bytes for its lifetime: 107 MB for the shipped fp32 pair)
    for session in (onnx_priors.runner.depth, onnx_priors.runner.pose):
        assert not [name for name, v in vars(session).items() if isinstance(v, (bytes, bytearray)) and len(v) > 1000]
    monkeypatch.setattr(tempfile, "tempdir", str(tmp_path / "missing"))  # (no temporary folder: from the bytes)
    no_tmp = Priors(checkpoint, precision="fp32", runtime="onnxruntime")
    assert torch.equal(no_tmp.inv_depth(frames), onnx_priors.inv_depth(frames))
    with pytest.raises(PriorsError, match="fp32 on the CPU"):
        Priors(checkpoint, precision="bf16", runtime="onnxruntime")
    with pytest.raises(PriorsError, match="runtime must be one of"):
        Priors(checkpoint, runtime="tensorrt")


@pytest.mark.parametrize("runtime", ["onnxruntime", "openvino"])
def test_the_runtimes_threads_sleep_between_calls(checkpoint, runtime):
    """Between two network calls the engine runs DIS and the BA on the same cores: the runtime's
    idle workers must not spin on them (ONNX Runtime's did by default: 2 threads ran sginit no
    faster than 1 on a 2-core AVX2 CPU). The CPU this process uses while it only sleeps is measured."""
    import time

    threads = torch.get_num_threads()
    torch.set_num_threads(2)  # (the runner takes torch's thread count)
    try:
        priors = Priors(checkpoint, precision="fp32", runtime=runtime)
    finally:
        torch.set_num_threads(threads)
    frames = torch.rand(2, 3, *SIZE)
    priors.relative_pose(frames[:1], frames[1:])
    idle_cpu = idle_wall = 0.0
    for _ in range(10):
        priors.relative_pose(frames[:1], frames[1:])
        cpu, wall = time.process_time(), time.perf_counter()
        time.sleep(0.02)
        idle_cpu += time.process_time() - cpu
        idle_wall += time.perf_counter() - wall
    assert idle_cpu / idle_wall < 0.3  # (cores busy while idle: 0.004 / 0.05; ONNX Runtime spinning, 0.99)


def test_exported_graphs_are_cached_by_the_networks_weights_and_settings(checkpoint, tmp_path, monkeypatch):
    """A second load of the same networks reads the export from the cache (the same outputs), also in
    another process; other weights or another pose gain get their own entry; an unusable cache only
    costs the export."""
    from sginit_ros.priors.runtime import _fingerprint, cache_dir

    monkeypatch.setenv("SGINIT_CACHE_DIR", str(tmp_path / "cache"))
    frames = torch.rand(2, 3, *SIZE)
    first = Priors(checkpoint, precision="fp32", runtime="onnxruntime")
    entries = list((cache_dir() / "onnx").glob("*.npz"))
    assert cache_dir() == tmp_path / "cache" and len(entries) == 1
    stamp = entries[0].stat().st_mtime_ns
    second = Priors(checkpoint, precision="fp32", runtime="openvino")
    assert entries[0].stat().st_mtime_ns == stamp and len(list((cache_dir() / "onnx").glob("*.npz"))) == 1
    assert torch.allclose(first.inv_depth(frames), second.inv_depth(frames), rtol=1e-4)
    key = _fingerprint((checkpoint.depth_net, checkpoint.pose_net), SIZE)
    assert key != _fingerprint((checkpoint.depth_net, checkpoint.pose_net), (SIZE[0], SIZE[1] + 32))
    gain = checkpoint.pose_net.translation_gain
    try:
        checkpoint.pose_net.translation_gain = gain * 2  # (not a weight: a setting the graph bakes in)
        assert _fingerprint((checkpoint.depth_net, checkpoint.pose_net), SIZE) != key
    finally:
        checkpoint.pose_net.translation_gain = gain
    path = tmp_path / "priors.pt"
    checkpoint.save(path)
    loads = []
    for seed in (1, 2):  # (each process draws the classifier that checkpoints do not store afresh)
        torch.manual_seed(seed)
        loads.append(load_checkpoint(path))
    assert not torch.equal(loads[0].depth_net.encoder.encoder.fc.weight, loads[1].depth_net.encoder.encoder.fc.weight)
    assert len({_fingerprint((c.depth_net, c.pose_net), SIZE) for c in loads}) == 1
    (tmp_path / "a_file").write_text("")
    monkeypatch.setenv("SGINIT_CACHE_DIR", str(tmp_path / "a_file"))  # (no folder can be made there)
    assert torch.allclose(Priors(checkpoint, precision="fp32", runtime="onnxruntime").inv_depth(frames),
                          first.inv_depth(frames), rtol=1e-5)


def test_the_openvino_runtime_sends_no_usage_statistics(tmp_path):
    """openvino's import starts a telemetry sender unless OPENVINO_TELEMETRY_OPTOUT is set."""
    import subprocess
    import sys

    script = ("import threading\n"
              "from sginit_ros.priors.api import Priors\n"
              "from sginit_ros.priors.checkpoint import PriorsMeta, new_checkpoint\n"
              "p = Priors(new_checkpoint(PriorsMeta(height=64, width=128)), runtime='openvino')\n"
              "assert p.runtime == 'openvino'\n"
              "import time; time.sleep(0.3)\n"
              "print(sorted(t.name for t in threading.enumerate()))\n")
    env = {k: v for k, v in os.environ.items() if k != "OPENVINO_TELEMETRY_OPTOUT"}
    env["SGINIT_CACHE_DIR"] = str(tmp_path)
    out = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=300, env=env)
    assert out.returncode == 0, out.stderr[-2000:]
    assert "MainThread" in out.stdout and "telemetry" not in out.stdout


def test_openvino_gives_the_checkpoints_outputs_in_fp32_and_near_them_in_bf16(checkpoint):
    """OpenVINO runs the same exported graphs: torch's fp32 outputs to float rounding in fp32; in bf16
    (native on CPUs with AVX512-BF16/AMX, else run in fp32 by OpenVINO) within bf16's rounding."""
    frames = torch.rand(3, 3, *SIZE)
    torch_priors = Priors(checkpoint, precision="fp32")
    for precision, depth_tol, pose_tol in (("fp32", 1e-4, 1e-5), ("bf16", 0.05, 0.05)):
        ov_priors = Priors(checkpoint, precision=precision, runtime="openvino")
        assert ov_priors.runtime == "openvino"
        assert ov_priors.depth_net is None and ov_priors.pose_net is None  # (the runtime holds the weights)
        for images in (frames[:1], frames):
            a, b = torch_priors.inv_depth(images), ov_priors.inv_depth(images)
            assert a.shape == b.shape and b.dtype == torch.float32
            assert float(((a - b).abs() / a).max()) < depth_tol, precision
        Ta = torch_priors.relative_pose(frames[:2], frames[1:])
        Tb = ov_priors.relative_pose(frames[:2], frames[1:])
        assert Tb.dtype == torch.float64 and float((Ta - Tb).abs().max()) < pose_tol, precision
    with pytest.raises(PriorsError, match="openvino priors runtime runs on the CPU"):
        Priors(checkpoint, device="meta", runtime="openvino")


def _monodepth2_layout(ckpt, folder):
    """Write a Monodepth2 model folder by its documented key layout."""
    folder.mkdir()
    strip = lambda state, prefix: {k[len(prefix):]: v for k, v in state.items() if k.startswith(prefix)}  # noqa
    enc = strip(ckpt.depth_net.state_dict(), "encoder.")
    enc.update({"height": SIZE[0], "width": SIZE[1], "use_stereo": False})
    torch.save(enc, folder / "encoder.pth")
    torch.save(strip(ckpt.depth_net.state_dict(), "decoder."), folder / "depth.pth")
    torch.save(strip(ckpt.pose_net.state_dict(), "encoder."), folder / "pose_encoder.pth")
    pose = strip(ckpt.pose_net.state_dict(), "decoder.")
    # released pose decoders predict 2 frames: 12 outputs, the first 6 for the pair
    pose["net.3.weight"] = torch.cat([pose["net.3.weight"], torch.randn_like(pose["net.3.weight"])])
    pose["net.3.bias"] = torch.cat([pose["net.3.bias"], torch.randn_like(pose["net.3.bias"])])
    torch.save(pose, folder / "pose.pth")


def test_monodepth2_import_reproduces_outputs(checkpoint, tmp_path):
    _monodepth2_layout(checkpoint, tmp_path / "mono_640x192")
    imported = import_monodepth2(tmp_path / "mono_640x192")
    images = torch.rand(2, 3, *SIZE)
    for a, b in zip(_outputs(imported, images), _outputs(checkpoint, images)):
        assert torch.allclose(a, b, atol=1e-6)
    assert (imported.meta.height, imported.meta.width) == SIZE


def _sc_depth_key(key: str) -> str:
    """Our key -> SC-Depth's (depth_net.decoder.upconvs0/1, dispconvs; pose_net.decoder.conv_squeeze, convs_pose)."""
    net, rest = key.split(".", 1)
    if rest.startswith("encoder."):
        return f"{net}.{rest}"
    parts = rest.split(".")
    idx = int(parts[2])
    if net == "depth_net":
        name = ("dispconvs", idx - 10) if idx >= 10 else (("upconvs0", "upconvs1")[idx % 2], idx // 2)
    else:
        name = ("conv_squeeze", None) if idx == 0 else ("convs_pose", idx - 1)
    mid = name[0] if name[1] is None else f"{name[0]}.{name[1]}"
    return ".".join([net, "decoder", mid] + parts[3:])


def test_sc_depth_lightning_checkpoint_imports_as_data(checkpoint, tmp_path):
    state = {}
    for net in ("depth_net", "pose_net"):
        for k, v in getattr(checkpoint, net).state_dict().items():
            if ".fc." not in k:
                state[_sc_depth_key(f"{net}.{k}")] = v
    assert "depth_net.decoder.upconvs1.4.conv.conv.weight" in state
    assert "pose_net.decoder.convs_pose.2.bias" in state
    path = tmp_path / "epoch=93-val_loss=0.1384.ckpt"
    torch.save({"epoch": 93, "state_dict": state, "hyper_parameters": argparse.Namespace(lr=1e-4)}, path)
    imported = import_sc_depth(path, SIZE)
    images = torch.rand(2, 3, *SIZE)
    disp, _ = _outputs(imported, images)
    checkpoint.depth_net.decoder.upsample_mode = "bilinear"  # SC-Depth's decoder upsamples bilinearly
    try:
        ref, _ = _outputs(checkpoint, images)
    finally:
        checkpoint.depth_net.decoder.upsample_mode = "nearest"
    assert torch.allclose(disp, ref, atol=1e-6)
    assert imported.meta.pose_format == "translation_euler" and imported.meta.upsample == "bilinear"


class _Evil:
    def __reduce__(self):
        import os
        return (os.system, ("touch /tmp/sginit_should_not_exist",))


def test_unreadable_or_unsafe_files_give_clear_errors(tmp_path):
    junk = tmp_path / "junk.pt"
    junk.write_bytes(b"\x00not a checkpoint" * 10)
    with pytest.raises(PriorsError, match="junk.pt"):
        load_checkpoint(junk)
    evil = tmp_path / "evil.pt"
    torch.save({"x": _Evil()}, evil)
    with pytest.raises(PriorsError, match="refused"):
        read_state_file(evil)
    other = tmp_path / "plain.pt"
    torch.save({"weights": torch.zeros(1)}, other)
    with pytest.raises(PriorsError, match="not an sginit priors checkpoint"):
        load_checkpoint(other)
    with pytest.raises(PriorsError, match="does not exist"):
        load_checkpoint(tmp_path / "missing.pt")
    with pytest.raises(PriorsError, match="missing"):
        import_monodepth2(tmp_path)


def _bad_checkpoints(folder, good) -> dict:
    """name -> path of a checkpoint broken in one way each."""
    import pickle

    data = good.read_bytes()
    files = {"empty": b"", "truncated": data[:len(data) // 3], "random": np.random.default_rng(0).bytes(4000)}
    paths = {}
    for name, content in files.items():
        paths[name] = folder / f"{name}.pt"
        paths[name].write_bytes(content)
    paths["pickled"] = folder / "pickled.pt"
    torch.save({"x": _Evil()}, paths["pickled"])
    paths["bare_pickle"] = folder / "bare_pickle.pt"
    paths["bare_pickle"].write_bytes(pickle.dumps(_Evil(), protocol=4))
    blob = torch.load(good, weights_only=True)
    key = next(k for k in blob["depth_net"] if k.endswith("conv1.weight"))
    blob["depth_net"][key] = torch.zeros(5, 5)
    paths["wrong_shape"] = folder / "wrong_shape.pt"
    torch.save(blob, paths["wrong_shape"])
    return paths


def test_every_broken_checkpoint_is_one_plain_line_and_exit_code_2(tmp_path, checkpoint, capsys):
    from sginit_ros.cli import main

    good = tmp_path / "good.pt"
    checkpoint.save(good)
    drive = tmp_path / "drive"
    assert main(["synth", "--out", str(drive), "--frames", "2", "--size", "64x96"]) == 0
    reasons = {"empty": "is empty", "truncated": "truncated or corrupt", "random": "not a PyTorch weights file",
               "pickled": r"refused: it holds a Python object \(posix.system\)", "bare_pickle": "refused",
               "wrong_shape": r"has shape \(5, 5\), the network needs \(64, 3, 7, 7\)"}
    capsys.readouterr()
    for name, path in _bad_checkpoints(tmp_path, good).items():
        code = main(["run", "--input", str(drive), "--out", str(tmp_path / f"out_{name}"), "--init", "sginit",
                     "--priors", str(path)])
        err = capsys.readouterr().err
        lines = [line for line in err.splitlines() if line.strip()]
        assert code == 2 and len(lines) == 1, (name, err)
        assert lines[0].startswith("sginit run: error: ") and str(path) in lines[0], (name, lines)
        assert re.search(reasons[name], lines[0]), (name, lines[0])
        assert "\x1b" not in err and "torch.load" not in err and "weights_only" not in err, (name, err)
    assert not Path("/tmp/sginit_should_not_exist").exists()
