"""The benchmarks (``python -m benchmarks.<name>``, tools/bench_*.py) on tiny inputs: their
measuring helpers give the numbers worked out by hand, and every benchmark returns the fields
BENCHMARKS.md uses. No timing is asserted (the machine is shared)."""

import json
import subprocess
import sys
from pathlib import Path

import pytest
import torch

from benchmarks import common, cost_volume, synth
from benchmarks.cost_volume import CASES, bench_cost_volumes
from benchmarks.data import bench_data
from benchmarks.export import bench_export
from benchmarks.models import bench_models, config_paths, fitting_pool_sizes
from benchmarks.realtime import MODELS, bench_realtime, targets_met
from benchmarks.train_step import bench_train_step, variant_configs
from semstereo.analysis.profile import count_parameters
from semstereo.config import Config, load_config
from semstereo.models import build_model
from semstereo.models.fastgfm import FastGFM

from engine_fixtures import make_synthetic

CPU = torch.device("cpu")
TINY = ["model.width=0.125", "model.spp_pool_sizes=[2,1,1,1]", "model.max_disp=16"]
SGNET_TINY = TINY + ["model.semantic.channels=16", "model.confidence.channels=4"]


def test_peak_alloc_counts_the_largest_live_set_not_the_sum():
    n = 1 << 20  # 4 MiB of float32

    def two_in_turn():
        a = torch.ones(n)
        del a
        b = torch.ones(n)
        return b

    def two_at_once():
        a, b = torch.ones(n), torch.ones(n)
        return a, b

    assert common.peak_alloc_mb(two_in_turn, CPU) == pytest.approx(4.0, abs=0.01)
    assert common.peak_alloc_mb(two_at_once, CPU) == pytest.approx(8.0, abs=0.01)


def test_peak_alloc_ignores_what_existed_before():
    keep = torch.ones(1 << 20)
    assert common.peak_alloc_mb(lambda: keep * 1, CPU) == pytest.approx(4.0, abs=0.01)


def test_interleaved_times_alternate_the_functions():
    order = []
    times = common.interleaved_times(
        {"a": lambda: order.append("a"), "b": lambda: order.append("b")}, CPU, warmup=1, runs=2
    )
    assert order == ["a", "b"] * 3
    assert {k: len(v) for k, v in times.items()} == {"a": 2, "b": 2}
    s = common.summary([3.0, 1.0, 2.0])
    assert (s["median_s"], s["min_s"], s["max_s"], s["runs"]) == (2.0, 1.0, 3.0, 3)


def test_machine_info_records_where_and_when():
    info = common.machine_info(CPU)
    for key in ("date_utc", "cpu", "cpu_count", "torch", "threads", "load_avg_start"):
        assert key in info
    assert info["torch"] == torch.__version__
    with common.num_threads(1):
        assert torch.get_num_threads() == 1


def test_cost_volume_benchmark_rows_agree_with_the_references():
    r = bench_cost_volumes(
        batch=1,
        channels=8,
        concat_channels=4,
        confidence_channels=(4, 6),
        groups=2,
        num_disparities=4,
        height=3,
        width=16,
        threads=[1],
        runs=1,
        warmup=0,
        backward_runs=1,
        device="cpu",
    )
    rows = r["results"]
    assert [(x["case"], x["pass"]) for x in rows] == [
        (c, p) for c in CASES for p in ("forward", "forward+backward")
    ]
    for row in rows:
        assert row["speedup"] > 0 and row["builder_peak_mb"] >= 0 and row["loop_peak_mb"] >= 0
        diff = row.get("max_abs_diff", row.get("max_abs_grad_diff"))
        assert diff < 1e-5
    gwc = next(x for x in rows if x["case"] == "gwc" and x["pass"] == "forward")
    assert gwc["volume_shape"] == [1, 2, 4, 3, 16]
    assert r["machine"]["load_avg_end"] is not None or r["machine"]["load_avg_start"] is None


def test_train_step_benchmark_variants_and_overhead():
    r = bench_train_step(
        size=(32, 64), runs=1, warmup=0, device="cpu", overrides=SGNET_TINY, memory=False
    )
    rows = r["results"]
    assert list(rows) == ["baseline", "+semantic", "+confidence", "+residual", "sgnet"]
    assert rows["baseline"]["step_overhead_pct"] == 0.0
    for row in rows.values():
        assert row["step_s"] > 0 and row["inference_s"] > 0
        assert {"forward_s", "loss_s", "backward_s", "optimizer_s"} <= set(row)
    assert rows["sgnet"]["params"] > rows["baseline"]["params"]
    by_module = r["by_module"]["sgnet"]
    assert {"encoder", "semantic", "confidence", "aggregation", "(loss)"} <= set(by_module)
    assert all(v["forward_s"] >= 0 and v["backward_s"] >= 0 for v in by_module.values())
    assert r["settings"]["max_disp"] == 16


def test_variant_configs_share_max_disp_and_pooling():
    cfgs = variant_configs(
        "configs/baselines/psmnet.yaml", "configs/sgnet/vkitti2_psmnet_sgnet.yaml"
    )
    base, sg = cfgs["baseline"], cfgs["sgnet"]
    assert base.model.spp_pool_sizes == sg.model.spp_pool_sizes == [32, 16, 8, 4]
    assert base.model.max_disp == sg.model.max_disp
    assert not base.model.semantic.enabled and sg.model.semantic.enabled
    assert (
        cfgs["+semantic"].model.semantic.enabled and not cfgs["+semantic"].model.confidence.enabled
    )
    assert not cfgs["+residual"].loss.boundary.enabled and cfgs["sgnet"].loss.boundary.enabled


def test_model_benchmark_counts_like_the_model(tmp_path):
    path = tmp_path / "tiny.yaml"
    path.write_text("name: tiny_models\nmodel: {width: 0.125, max_disp: 16}\n")
    r = bench_models(
        configs=[str(path)], size=(32, 64), flops_size=(32, 64), runs=1, warmup=0, device="cpu"
    )
    (row,) = r["results"]
    cfg = load_config(path, ["model.spp_pool_sizes=[8,4,2,1]"])
    assert row["params"] == count_parameters(build_model(cfg))[0]
    assert row["spp_pool_sizes"] == [8, 4, 2, 1]  # PSMNet's 64 halved until 4 x 8 <= 32
    assert row["flops"] > 0 and row["infer_s"] > 0


def test_pool_sizes_and_config_globs():
    assert fitting_pool_sizes([64, 32, 16, 8], (256, 512)) == [64, 32, 16, 8]
    assert fitting_pool_sizes([64, 32, 16, 8], (160, 320)) == [32, 16, 8, 4]
    assert fitting_pool_sizes([64, 32, 16, 8], (375, 1242)) == [64, 32, 16, 8]
    assert len(config_paths(["configs/baselines/*.yaml"])) == 3
    with pytest.raises(FileNotFoundError, match="no model config"):
        config_paths(["configs/nothing/*.yaml"])


def test_data_benchmark_on_a_tiny_tree(tmp_path):
    root = make_synthetic(tmp_path / "vk")
    r = bench_data(
        root=str(root),
        variation="clone",
        crops=[(32, 96)],
        workers=[0],
        batch=2,
        batches=2,
        stage_samples=2,
        step=True,
        step_runs=1,
        device="cpu",
        overrides=SGNET_TINY,
    )
    (row,) = r["results"]
    assert row["samples"] == 4
    assert row["stages"]["decode_ms"] > 0 and row["stages"]["transform_ms"] > 0
    assert row["loader"][0]["workers"] == 0 and row["loader"][0]["samples_per_s"] > 0
    assert row["train_step"]["samples_per_s"] > 0


def test_cost_volume_tool_prints_and_writes_json(tmp_path, capsys):
    out = tmp_path / "cv.json"
    argv = ["--batch", "1", "--channels", "4", "--concat-channels", "2", "--groups", "2"]
    argv += ["--confidence-channels", "2,4", "--disparities", "3", "--height", "2"]
    argv += ["--width", "8", "--threads", "1", "--runs", "1", "--warmup", "0"]
    argv += ["--cases", "gwc", "--no-backward", "--device", "cpu", "--out", str(out)]
    assert cost_volume.main(argv) == 0
    printed = json.loads(capsys.readouterr().out)
    assert printed == json.loads(out.read_text())
    assert printed["benchmark"] == "cost_volume" and len(printed["results"]) == 1
    assert "command" in printed


def test_synth_benchmark_times_a_tiny_tree(tmp_path, capsys):
    out = tmp_path / "synth.json"
    argv = ["--scenes", "1", "--frames-per-scene", "2", "--variations", "clone", "--size"]
    argv += ["32x64", "--workers", "1", "--stats-step", "1", "--keep", str(tmp_path / "t")]
    assert synth.main([*argv, "--out", str(out)]) == 0
    printed = json.loads(capsys.readouterr().out)
    assert printed == json.loads(out.read_text())
    assert printed["frames"] == 2 and printed["size_hw"] == [32, 64]
    assert len(list((tmp_path / "t").rglob("rgb_*.jpg"))) == 4  # 2 frames x 2 views


def test_tools_scripts_start_the_benchmark_modules(tmp_path):
    # run from another folder: the script finds the repository's benchmarks package itself
    root = Path(__file__).resolve().parents[1]
    scripts = sorted((root / "tools").glob("bench_*.py"))
    names = {s.stem.removeprefix("bench_") for s in scripts}
    assert names == {"cost_volume", "data", "export", "models", "realtime", "synth", "train_step"}
    for script in scripts:
        done = subprocess.run(
            [sys.executable, str(script), "--help"], cwd=tmp_path, capture_output=True, text=True
        )
        assert done.returncode == 0, done.stderr
        assert "--device" in done.stdout or "--workers" in done.stdout, script.name


def test_realtime_benchmark_rows_ratios_and_targets(tmp_path):
    # PSMNet at this size needs its pooling kernels cut (the real-time networks would ignore it)
    psmnet = tmp_path / "psmnet_tiny.yaml"
    psmnet.write_text(
        f"base: {Path(__file__).resolve().parents[1] / MODELS['psmnet']}\n"
        "model: {spp_pool_sizes: [2, 1]}\n"
    )
    models = {**MODELS, "psmnet": str(psmnet)}
    r = bench_realtime(
        models=models,
        infer_size=(64, 96),
        train_size=(64, 96),
        flops_sizes=[(64, 96)],
        runs=1,
        warmup=0,
        device="cpu",
        overrides=["model.width=0.25", "model.max_disp=32"],
    )
    rows = r["results"]
    assert set(rows) == set(MODELS)
    for name, row in rows.items():
        model = build_model(load_config(models[name], ["model.width=0.25", "model.max_disp=32"]))
        assert row["params"] == count_parameters(model)[0], name
        assert row["macs"]["64x96"] == row["flops"]["64x96"] // 2 > 0
        for key in ("inference_s", "inference_cpu_s", "train_s", "train_cpu_s"):
            assert row[key] > 0, (name, key)
        assert ("train_peak_mb" in row) == (name != "psmnet")
    ratios = r["ratios"]["cpu_time"]
    cpu = {n: (row["inference_cpu_s"], row["train_cpu_s"]) for n, row in rows.items()}
    want = round(cpu["psmnet"][0] / cpu["famnet"][0], 3)
    assert ratios["inference: PSMNet / FAMNet >= 10"] == want
    want = round(cpu["psmnet"][1] / cpu["famnet_sgnet"][1], 3)
    assert ratios["training step: PSMNet / FAMNet + SGNet >= 8"] == want
    assert r["targets_met"] == targets_met(ratios) and len(r["targets_met"]) == 3
    assert targets_met({"inference: FAMNet + SGNet / FAMNet <= 1.3": 1.31}) == {
        "inference: FAMNet + SGNet / FAMNet <= 1.3": False
    }
    assert targets_met({"inference: PSMNet / FAMNet >= 10": 10.0}) == {
        "inference: PSMNet / FAMNet >= 10": True
    }


@pytest.mark.slow
@pytest.mark.filterwarnings("ignore::FutureWarning")
def test_export_benchmark_times_both_and_checks_parity():
    pytest.importorskip("onnxruntime")

    def tiny():
        torch.manual_seed(0)
        return FastGFM(width=0.25, max_disp=16), Config()

    r = bench_export(models={"tiny": tiny}, size=(40, 70), runs=2, warmup=0)
    (row,) = r["results"]
    assert row["model"] == "tiny" and row["max_disp_diff_px"] <= 0.01
    assert row["eager"]["runs"] == row["onnxruntime"]["runs"] == 2
    assert row["speedup"] == pytest.approx(
        row["eager"]["median_s"] / row["onnxruntime"]["median_s"], rel=1e-2
    )
    assert row["onnx_mb"] > 0 and row["params"] == count_parameters(tiny()[0])[0]
    assert r["machine"]["onnxruntime"] and r["settings"]["size"] == [40, 70]
