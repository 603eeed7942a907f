"""``semstereo predict``: batched, streamed inference on folders (batches equal single pairs,
bounded read-ahead, one line per broken pair and exit 1) and the KITTI submission (layout,
original sizes, devkit decoding, the zip's names, the refusals)."""

import json
import threading
import zipfile

import cv2
import numpy as np
import pytest
import torch
from PIL import Image

import semstereo.engine.predict as predict_lib
from semstereo.cli import main
from semstereo.data import io
from semstereo.engine.run import model_from_checkpoint

from data_fixtures import coord_image
from engine_fixtures import make_synthetic, train_tiny

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def ckpts(tmp_path_factory):
    root = tmp_path_factory.mktemp("predict")
    data = make_synthetic(root / "vkitti2")
    return {
        "tiny": train_tiny(data, root / "tiny", 30),  # max_disp 16
        "kitti": train_tiny(data, root / "kitti", 30, model={"max_disp": 192}),
    }


def eager_disp(ckpt, left: np.ndarray, right: np.ndarray) -> np.ndarray:
    """The model run directly on one pair (uint8 [H, W, 3]), as evaluation normalises."""
    model, cfg, _ = model_from_checkpoint(ckpt)
    mean = torch.tensor(cfg.data.mean).view(1, 3, 1, 1)
    std = torch.tensor(cfg.data.std).view(1, 3, 1, 1)
    views = [
        (torch.from_numpy(x).permute(2, 0, 1)[None].contiguous().float() / 255 - mean) / std
        for x in (left, right)
    ]
    with torch.no_grad():
        return model(*views)["disp"][0, 0].numpy()


def write_pair(folder_l, folder_r, name, size, seed, shift=2):
    img = coord_image(*size, seed=seed)
    io.write_image(folder_l / name, img)
    io.write_image(folder_r / name, np.roll(img, -shift, axis=1))


def test_batches_of_mixed_sizes_equal_single_pairs(ckpts, tmp_path):
    lefts, rights = tmp_path / "L", tmp_path / "R"
    sizes = [(40, 64), (40, 64), (40, 64), (36, 70), (40, 64)]  # a size change splits a batch
    for i, size in enumerate(sizes):
        write_pair(lefts, rights, f"f{i}.png", size, seed=i)
    outs = {}
    for batch in (1, 2):
        out = tmp_path / f"b{batch}"
        args = ["--left", str(lefts), "--right", str(rights), "--batch-size", str(batch)]
        rc = main(["predict", "--checkpoint", str(ckpts["tiny"]), "--out", str(out), *args])
        assert rc == 0
        outs[batch] = {i: np.load(out / f"f{i}_disp.npy") for i in range(len(sizes))}
    for i, size in enumerate(sizes):
        assert outs[2][i].shape == size
        np.testing.assert_allclose(outs[2][i], outs[1][i], atol=1e-3)
        views = [io.read_image(folder / f"f{i}.png") for folder in (lefts, rights)]
        ref = eager_disp(ckpts["tiny"], *views)
        np.testing.assert_allclose(outs[1][i], ref, atol=1e-4)


def test_broken_pairs_are_named_and_the_rest_still_run(ckpts, tmp_path, capsys):
    lefts, rights = tmp_path / "L", tmp_path / "R"
    for i in range(3):
        write_pair(lefts, rights, f"ok{i}.png", (40, 64), seed=i)
    (lefts / "garbage.png").write_bytes(b"not a png")
    (rights / "garbage.png").write_bytes(b"not a png")
    write_pair(lefts, rights, "sizes.png", (40, 64), seed=7)
    io.write_image(rights / "sizes.png", coord_image(40, 60, seed=7))
    write_pair(lefts, rights, "grey.png", (40, 64), seed=8)
    Image.fromarray(coord_image(40, 64, seed=8)[..., 0]).save(lefts / "grey.png")  # 1 channel
    out = tmp_path / "out"
    rc = main(["predict", "--checkpoint", str(ckpts["tiny"]), "--left", str(lefts),
               "--right", str(rights), "--out", str(out), "--batch-size", "2"])  # fmt: skip
    assert rc == 1
    captured = capsys.readouterr()
    assert json.loads(captured.out.strip().splitlines()[-1]) == {
        "pairs": 3, "failed": 3, "out": str(out)
    }  # fmt: skip
    lines = [line for line in captured.err.splitlines() if line.startswith("semstereo predict:")]
    assert len(lines) == 4  # one per broken pair, then the summary naming them
    assert "garbage.png" in lines[0] and "cannot decode" in lines[0]
    assert "grey.png is greyscale" in lines[1]
    assert "sizes.png is 40x60 but its left image" in lines[2]
    assert "3 pairs failed: garbage.png, grey.png, sizes.png" in lines[3]
    for i in range(3):
        assert (out / f"ok{i}_disp.png").is_file() and (out / f"ok{i}_sem.png").is_file()
    assert not list(out.glob("garbage*")) and not list(out.glob("sizes*"))


def test_read_ahead_is_bounded(ckpts, tmp_path, monkeypatch):
    # thousands of pairs must not pile up: loaded but not yet written stays <= 3 batches
    lefts, rights = tmp_path / "L", tmp_path / "R"
    for i in range(12):
        write_pair(lefts, rights, f"f{i:02d}.png", (36, 48), seed=i)
    state = {"in_flight": 0, "most": 0}
    lock = threading.Lock()  # the pairs are read by several threads
    real_load, real_write = predict_lib.load_pair, predict_lib.write_prediction

    def load(*args):
        pair = real_load(*args)
        with lock:
            state["in_flight"] += 1
            state["most"] = max(state["most"], state["in_flight"])
        return pair

    def write(*args, **kwargs):
        real_write(*args, **kwargs)
        with lock:
            state["in_flight"] -= 1

    monkeypatch.setattr(predict_lib, "load_pair", load)
    monkeypatch.setattr(predict_lib, "write_prediction", write)
    result = predict_lib.predict_pairs(ckpts["tiny"], lefts, rights, tmp_path / "out", batch_size=2)
    assert len(result.written) == 12 and not result.failures
    assert 2 <= state["most"] <= 6


def test_device_and_amp_refusals(ckpts, tmp_path, capsys):
    img = tmp_path / "a.png"
    io.write_image(img, coord_image(36, 48))
    base = ["predict", "--checkpoint", str(ckpts["tiny"]), "--left", str(img), "--right",
            str(img), "--out", str(tmp_path / "o")]  # fmt: skip
    assert main([*base, "--amp", "--device", "cpu"]) == 2
    assert "--amp needs a CUDA device" in capsys.readouterr().err
    if not torch.cuda.is_available():
        assert main([*base, "--device", "cuda"]) == 2
        assert "CUDA is not available" in capsys.readouterr().err
    assert main(["predict", "--checkpoint", str(ckpts["tiny"]), "--out", "o"]) == 2
    assert "needs --left and --right" in capsys.readouterr().err


# --- KITTI submission -------------------------------------------------------------------
SIZES = {0: (37, 71), 1: (38, 69), 2: (37, 71)}  # mixed original sizes, as KITTI's


def make_test_split(root, dataset):
    left, right = {"kitti2015": ("image_2", "image_3"), "kitti2012": ("colored_0", "colored_1")}[
        dataset
    ]
    for i, size in SIZES.items():
        write_pair(root / "testing" / left, root / "testing" / right, f"{i:06d}_10.png", size, i)
    return root, root / "testing" / left, root / "testing" / right


@pytest.mark.parametrize("dataset, folder", [("kitti2015", "disp_0/"), ("kitti2012", "")])
def test_kitti_submission_layout_sizes_and_values(ckpts, tmp_path, capsys, dataset, folder):
    root, lefts, rights = make_test_split(tmp_path / dataset, dataset)
    out = tmp_path / "sub"
    rc = main(["predict", "--checkpoint", str(ckpts["kitti"]), "--kitti-submission",
               "--dataset", dataset, "--data-root", str(root), "--out", str(out),
               "--batch-size", "2"])  # fmt: skip
    assert rc == 0
    captured = capsys.readouterr()
    assert "server expects" in captured.err  # 3 of the benchmark's 200 / 195 images
    archive = zipfile.ZipFile(out / f"{dataset}_submission.zip")
    names = [f"{folder}{i:06d}_10.png" for i in SIZES]
    assert sorted(archive.namelist()) == names
    for i, size in SIZES.items():
        name = f"{i:06d}_10.png"
        raw = cv2.imread(str(out / "disp_0" / name), cv2.IMREAD_UNCHANGED)
        assert raw.dtype == np.uint16 and raw.shape == size  # original size, one channel
        assert archive.read(f"{folder}{name}") == (out / "disp_0" / name).read_bytes()
        decoded = raw.astype(np.float64) / 256.0  # the devkit's rule; valid = raw > 0
        pred = eager_disp(ckpts["kitti"], io.read_image(lefts / name), io.read_image(rights / name))
        assert (raw > 0).all()
        assert np.abs(decoded - np.maximum(pred, 0)).max() <= 1 / 256


def test_kitti_submission_refusals(ckpts, tmp_path, capsys):
    root, lefts, rights = make_test_split(tmp_path / "k15", "kitti2015")
    base = ["predict", "--kitti-submission", "--dataset", "kitti2015", "--data-root", str(root)]
    out = tmp_path / "sub"
    assert main([*base, "--checkpoint", str(ckpts["tiny"]), "--out", str(out)]) == 2
    assert "model.max_disp=16, below the 192 px" in capsys.readouterr().err
    io.write_image(rights / "000001_10.png", coord_image(38, 70, seed=1))
    assert main([*base, "--checkpoint", str(ckpts["kitti"]), "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert "000001_10.png is 38x70 but its left image" in err and "38x69" in err
    assert not (out / "kitti2015_submission.zip").exists()
    assert main([*base, "--checkpoint", str(ckpts["kitti"]), "--out", str(out), "--amp"]) == 2
    assert "--amp does not go with --kitti-submission" in capsys.readouterr().err
