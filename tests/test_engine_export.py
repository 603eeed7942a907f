"""``semstereo export``: every backbone in both formats, run in ONNX Runtime / torch.jit.load and
compared with the eager model (normalised and padded by the model itself, not by the export
wrapper); ``--dynamic`` at sizes other than the exported one; the refusals and the parity
failure's exit status."""

import json

import numpy as np
import pytest
import torch

from semstereo.cli import main
from semstereo.config import Config, config_from_dict
from semstereo.data.labels import get_label_set
from semstereo.engine import export as export_lib
from semstereo.engine.export import DeployModel, export_model, stereo_sample
from semstereo.engine.run import model_from_checkpoint, run_training
from semstereo.errors import CommandError
from semstereo.models.cost_volumes import build_volume
from semstereo.models.fastgfm import FastGFM
from semstereo.models.realtime import FAMNet

from engine_fixtures import make_synthetic, tiny_config

onnxruntime = pytest.importorskip("onnxruntime", reason="pip install 'semstereo[deploy]'")
pytest.importorskip("onnxscript", reason="pip install 'semstereo[deploy]'")

pytestmark = [
    pytest.mark.slow,
    pytest.mark.filterwarnings("ignore::FutureWarning", "ignore::torch.jit.TracerWarning"),
]
TOL = 0.01  # px, the command's tolerance


@pytest.fixture(scope="module")
def checkpoints(tmp_path_factory):
    """Tiny trained checkpoints: SGNet on PSMNet (all semantic modules) and GwcNet-gc."""
    root = tmp_path_factory.mktemp("export")
    data = make_synthetic(root / "vkitti2")
    train = {"max_steps": 30, "ckpt_every": 30, "log_every": 30, "image_every": 0}
    psm = config_from_dict(tiny_config(data, train=train))
    gwc = config_from_dict(
        tiny_config(
            data,
            train=train,
            loss={
                "disp_weights": [0.5, 0.5, 0.7, 1.0],
                "boundary": {"enabled": False},
                "smooth": {"enabled": False},
            },  # fmt: skip
            model={
                "backbone": "gwcnet",
                "cost_volume": {"type": "gwc_concat", "groups": 8},
                "semantic": {"enabled": False},
                "confidence": {"enabled": False},
                "residual": {"enabled": False},
            },
        )
    )
    out = {}
    for name, cfg in (("psmnet", psm), ("gwcnet", gwc)):
        run_training(cfg, root / name, progress=False)
        out[name] = root / name / "checkpoints" / "step_0000030.pt"
    return out


def eager(model, cfg, left: np.ndarray, right: np.ndarray) -> dict:
    """The reference: normalised as predict does it, padded and cropped by the model itself."""
    mean = torch.tensor(cfg.data.mean).view(1, 3, 1, 1)
    std = torch.tensor(cfg.data.std).view(1, 3, 1, 1)
    norm = [(torch.from_numpy(x).float() / 255.0 - mean) / std for x in (left, right)]
    with torch.no_grad():
        return model(*norm)


def run_onnx(path, left, right):
    session = onnxruntime.InferenceSession(str(path), providers=["CPUExecutionProvider"])
    return session, session.run(None, {"left": left, "right": right})


def test_psmnet_sgnet_checkpoint_exports_onnx_dynamic_and_torchscript(checkpoints, tmp_path):
    ckpt = checkpoints["psmnet"]
    model, cfg, _ = model_from_checkpoint(ckpt)
    onnx_path = tmp_path / "sgnet.onnx"
    rc = main(["export", "--checkpoint", str(ckpt), "--format", "onnx", "--out", str(onnx_path),
               "--size", "48x80", "--dynamic", "--outputs", "disp,sem,confidence"])  # fmt: skip
    assert rc == 0
    summary = json.loads((tmp_path / "sgnet.onnx.json").read_text())
    assert summary["passed"] and [c["size"] for c in summary["checks"]] == [[48, 80], [67, 101]]
    assert summary["opset"] >= 18 and summary["checks"][0]["disp_over"] == 0
    # any size, also ones the command did not check; one not a multiple of the stride
    for size in [(48, 80), (37, 70), (64, 112)]:
        left, right = stereo_sample(size, seed=5)
        session, (disp, sem, conf) = run_onnx(onnx_path, left, right)
        ref = eager(model, cfg, left, right)
        assert disp.shape == (1, 1, *size) and disp.dtype == np.float32
        assert np.abs(disp - ref["disp"].numpy()).max() <= TOL
        assert sem.shape == (1, *size) and sem.dtype == np.int64
        assert (sem == ref["sem_logits"].argmax(1).numpy()).mean() > 0.999
        assert conf.shape == tuple(ref["confidence"].shape)  # [1, 1, D, ceil(H/4), ceil(W/4)]
        assert np.abs(conf - ref["confidence"].numpy()).max() <= 5e-3  # a sigmoid, 0..1
    assert [i.name for i in session.get_inputs()] == ["left", "right"]
    assert [o.name for o in session.get_outputs()] == ["disp", "sem", "confidence"]
    meta = json.loads(session.get_modelmeta().custom_metadata_map["semstereo"])
    assert meta["max_disp"] == 16 and meta["label_set"] == "vkitti2" and meta["dynamic"]
    assert meta["classes"] == list(get_label_set("vkitti2").classes)

    ts_path = tmp_path / "sgnet.pt"
    rc = main(["export", "--checkpoint", str(ckpt), "--format", "torchscript", "--out",
               str(ts_path), "--size", "37x70", "--outputs", "disp,sem_logits"])  # fmt: skip
    assert rc == 0
    traced = torch.jit.load(str(ts_path))
    left, right = stereo_sample((37, 70), seed=6)
    ref = eager(model, cfg, left, right)
    for dtype in (torch.float32, torch.uint8):  # the trace takes uint8 as well
        with torch.no_grad():
            disp, logits = traced(
                torch.from_numpy(left).to(dtype), torch.from_numpy(right).to(dtype)
            )
        assert (disp - ref["disp"]).abs().max() <= TOL
        torch.testing.assert_close(logits, ref["sem_logits"], atol=1e-4, rtol=0)


def test_gwcnet_checkpoint_exports_onnx_uint8_and_torchscript(checkpoints, tmp_path):
    ckpt = checkpoints["gwcnet"]
    model, cfg, _ = model_from_checkpoint(ckpt)
    left, right = stereo_sample((40, 72), seed=7)
    ref = eager(model, cfg, left, right)["disp"].numpy()
    path = tmp_path / "gwc.onnx"
    rc = main(["export", "--checkpoint", str(ckpt), "--format", "onnx", "--out", str(path),
               "--size", "40x72", "--input-dtype", "uint8"])  # fmt: skip
    assert rc == 0
    session, (disp,) = run_onnx(path, left.astype(np.uint8), right.astype(np.uint8))
    assert session.get_inputs()[0].type == "tensor(uint8)"
    assert np.abs(disp - ref).max() <= TOL
    path = tmp_path / "gwc.pt"
    rc = main(["export", "--checkpoint", str(ckpt), "--format", "torchscript", "--out",
               str(path), "--size", "40x72"])  # fmt: skip
    assert rc == 0
    with torch.no_grad():
        (disp,) = torch.jit.load(str(path))(torch.from_numpy(left), torch.from_numpy(right))
    assert np.abs(disp.numpy() - ref).max() <= TOL


@pytest.mark.parametrize("fmt", ["onnx", "torchscript"])
def test_realtime_family_exports(fmt, tmp_path):
    # built directly (tiny widths): FAMNet with SGNet's modules (convex upsampling, MAA, FACV,
    # top-k) and Fast-GFM with DFM (scaled-dot-product attention) and CFV
    cfg = Config()
    torch.manual_seed(0)
    famnet = FAMNet(width=0.25, max_disp=16, semantic_channels=16, confidence=True,
                    residual=True, confidence_channels=4,
                    num_classes=get_label_set(cfg.data.label_set).num_classes)  # fmt: skip
    fastgfm = FastGFM(width=0.25, max_disp=16, feature_modulation="dfm")
    # at one size: a dynamic export costs a minute here (the PSMNet test above has one)
    for name, model, outputs in (("famnet", famnet, ["sem"]), ("fastgfm", fastgfm, [])):
        model.eval()
        path = tmp_path / f"{name}.{fmt}"
        result = export_model(model, cfg, path, fmt=fmt, size=(40, 70), outputs=["disp", *outputs])
        assert result.passed, (name, result.checks)
        left, right = stereo_sample((40, 70), seed=8)  # another pair than the command's
        ref = eager(model, cfg, left, right)["disp"].numpy()
        if fmt == "onnx":
            _, got = run_onnx(path, left, right)
        else:
            with torch.no_grad():
                got = torch.jit.load(str(path))(torch.from_numpy(left), torch.from_numpy(right))
            got = [t.numpy() for t in got]
        assert got[0].shape == (1, 1, 40, 70)
        assert np.abs(got[0] - ref).max() <= TOL, name


def test_deploy_model_pads_and_crops_like_the_model():
    # the wrapper's own padding (normalise, pad, crop) equals the model's internal padding
    torch.manual_seed(0)
    cfg = Config()
    model = FastGFM(width=0.25, max_disp=16).eval()
    deploy = DeployModel(model, mean=cfg.data.mean, std=cfg.data.std)
    left, right = stereo_sample((35, 67), seed=9)
    with torch.no_grad():
        (disp,) = deploy(torch.from_numpy(left), torch.from_numpy(right))
    torch.testing.assert_close(disp, eager(model, cfg, left, right)["disp"], atol=1e-5, rtol=0)


def test_refusals_say_what_to_do(checkpoints, tmp_path, capsys):
    ckpt = str(checkpoints["gwcnet"])
    base = ["export", "--checkpoint", ckpt, "--out", str(tmp_path / "m")]
    assert main([*base, "--format", "torchscript", "--dynamic"]) == 2
    assert "--dynamic needs --format onnx" in capsys.readouterr().err
    assert main([*base, "--format", "onnx", "--outputs", "disp,sem"]) == 2
    err = capsys.readouterr().err
    assert "--outputs sem" in err and "offers disp" in err
    assert main([*base, "--format", "onnx", "--opset", "17"]) == 2
    assert "writes opset 18 or newer" in capsys.readouterr().err
    assert main([*base, "--format", "onnx", "--size", "12x40"]) == 2
    assert "at least 17" in capsys.readouterr().err
    assert not list(tmp_path.iterdir())


def test_parity_failure_exits_1(checkpoints, tmp_path, monkeypatch, capsys):
    real = export_lib.run_exported

    def off_by_a_little(*args):
        return [out + 0.02 for out in real(*args)]  # a file whose disparity is 0.02 px off

    monkeypatch.setattr(export_lib, "run_exported", off_by_a_little)
    path = tmp_path / "m.pt"
    rc = main(["export", "--checkpoint", str(checkpoints["gwcnet"]), "--format", "torchscript",
               "--out", str(path), "--size", "40x72"])  # fmt: skip
    assert rc == 1
    captured = capsys.readouterr()
    assert "parity check failed" in captured.err and "0.0200 px" in captured.err
    assert "disp max |diff| 2.00e-02 px (2880 of 2880 pixels above 0.01 px)" in captured.out
    assert path.exists() and not json.loads((tmp_path / "m.pt.json").read_text())["passed"]


def test_a_capture_failure_names_the_model_file():
    with pytest.raises(ValueError) as e:
        build_volume([], 4)
    where = export_lib._where_it_failed(e.value)
    assert where.startswith("semstereo/models/cost_volumes.py:") and "(_prepare)" in where
    deploy = DeployModel(FastGFM(width=0.25, max_disp=16), mean=[0] * 3, std=[1] * 3)
    error = export_lib._capture_failed("torch.export", deploy, e.value)
    assert isinstance(error, CommandError)
    assert "torch.export of FastGFM failed in semstereo/models/cost_volumes.py:" in str(error)
