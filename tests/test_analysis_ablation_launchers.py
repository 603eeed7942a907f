"""Ablation launchers: parallel workers on the CPU, torchrun, submitit's local executor and
the requeue of a pre-empted job; the same skipping, failures and table whichever ran them."""

from __future__ import annotations

import os
import signal
import sys

import pytest
import yaml

from semstereo import cli
from semstereo.analysis.ablation import (
    LauncherSpec,
    ProcessPoolLauncher,
    SubmititLauncher,
    load_grid,
    make_cell,
    run_grid,
)
from semstereo.analysis.ablation import cell as ablation_cell
from semstereo.analysis.ablation.launchers import CellJob, submitit_parameters
from semstereo.engine.trainer import Trainer
from semstereo.errors import CommandError
from semstereo.osutil import usable_cpus

from ablation_fixtures import BASELINE, read_json, table_rows, write_grid
from engine_fixtures import make_synthetic


@pytest.fixture(scope="module")
def data_root(tmp_path_factory):
    return make_synthetic(tmp_path_factory.mktemp("launcher_data") / "vkitti2")


TWO = [{"name": "Baseline", "overrides": BASELINE}, {"name": "SGNet"}]


def forbid_training(monkeypatch):
    def forbidden(*args, **kwargs):
        raise AssertionError("nothing may be trained again")

    monkeypatch.setattr(ablation_cell, "run_training", forbidden)
    monkeypatch.setattr(ablation_cell, "profile_model", forbidden)


@pytest.mark.slow
def test_two_jobs_on_the_cpu_then_a_rerun_with_one_trains_nothing(tmp_path, data_root, monkeypatch):
    """--jobs 2: two workers at once, each with half the cores; the records, comparisons and
    table are those of the in-process runner, and a --jobs 1 rerun reuses every run."""
    grid = write_grid(tmp_path, data_root, TWO)
    out = tmp_path / "out"
    args = ["ablate", str(grid), "--out", str(out), "--seeds", "2", "--jobs", "2"]
    assert cli.main(args) == 0
    doc = read_json(out / "ablation.json")
    assert doc["failed"] == [] and [s["status"] for s in doc["variants"]] == ["finished"] * 2
    threads = max(1, usable_cpus() // 2)
    for run in doc["runs"]:
        run_dir = out / run["variant"] / f"seed_{run['seed']}"
        assert run["trained"] and (out / run["per_image"]).is_file()
        stored = yaml.safe_load((run_dir / "config.yaml").read_text())
        assert stored["seed"] == run["seed"] and stored["train"]["num_threads"] == threads
        assert "ablate --run-cell" in (run_dir / "ablation_worker.log").read_text()
        assert "attempt" not in run
    # two seeds of SGNet against Baseline: the seed-level t-test, 1 degree of freedom
    comps = doc["comparisons"]
    assert [c["metric"] for c in comps] == ["epe", "d1", "bad3", "epe_0-2"]
    assert {(c["method"], c["n_seeds"], c["n_images"]) for c in comps} == {("seed_t", 2, 2)}
    assert "1 degree of freedom" in (out / "ablation.md").read_text()
    rows = table_rows((out / "ablation.md").read_text())
    assert [r[0] for r in rows] == ["Baseline", "SGNet"]

    forbid_training(monkeypatch)
    again = run_grid(grid, out, seeds=2, verbose=False)  # --jobs 1, in this process
    assert again["failed"] == [] and [r["trained"] for r in again["runs"]] == [False] * 4
    assert [c["estimate"] for c in again["comparisons"]] == [c["estimate"] for c in comps]


def test_a_worker_that_dies_without_a_result_is_a_failed_run(tmp_path, data_root, monkeypatch):
    grid = write_grid(tmp_path, data_root, [{"name": "SGNet"}])
    out = tmp_path / "out"

    def dies(self, spec):
        return [sys.executable, "-c", "import sys; sys.exit(3)"]

    monkeypatch.setattr(ProcessPoolLauncher, "command", dies)
    doc = run_grid(grid, out, jobs=2, seeds=2, verbose=False)
    assert [f["seed"] for f in doc["failed"]] == [0, 1]
    assert "worker exited with status 3 without writing its result" in doc["failed"][0]["error"]
    assert "exited with status 3" in (out / "SGNet" / "seed_0" / "ablation_error.txt").read_text()


def test_torchrun_command_and_gpu_checks(tmp_path, data_root):
    pool = ProcessPoolLauncher(jobs=1, torchrun=True, nproc_per_run=2)
    assert pool.command(tmp_path / "spec.json") == [
        sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc_per_node=2",
        "-m", "semstereo", "ablate", "--run-cell", str(tmp_path / "spec.json"),
    ]  # fmt: skip
    assert ProcessPoolLauncher(jobs=1).command(tmp_path / "s.json") == [
        sys.executable, "-m", "semstereo", "ablate", "--run-cell", str(tmp_path / "s.json"),
    ]  # fmt: skip
    grid = write_grid(tmp_path, data_root, [{"name": "SGNet"}], train_device="cuda")
    with pytest.raises(CommandError, match="GPUs, but 0 are visible"):
        run_grid(grid, tmp_path / "out", launcher="torchrun", nproc_per_run=2, verbose=False)
    with pytest.raises(CommandError, match="--launcher must be one of"):
        run_grid(grid, tmp_path / "out", launcher="mpi", verbose=False)
    assert not (tmp_path / "out").exists()


@pytest.mark.slow
def test_torchrun_runs_a_run_as_a_two_process_ddp_job(tmp_path, data_root):
    grid = write_grid(tmp_path, data_root, [{"name": "SGNet"}])
    out = tmp_path / "out"
    doc = run_grid(grid, out, launcher="torchrun", nproc_per_run=2, verbose=False)
    assert doc["failed"] == [], doc["failed"]
    run = doc["runs"][0]
    assert run["status"] == "finished" and run["trained"] and run["num_images"] == 2
    log = (out / "SGNet" / "seed_0" / "train.log").read_text()
    assert "world size 2" in log
    # rank 0 alone wrote the record and profiled
    assert read_json(out / "SGNet" / "seed_0" / "ablation_result.json")["status"] == "finished"


@pytest.mark.slow
def test_submitit_local_executor_runs_the_grid_end_to_end(tmp_path, data_root, monkeypatch):
    """A real submitit path without Slurm: each run a job of submitit's local executor."""
    pytest.importorskip("submitit")
    launcher = {"cluster": "local", "timeout_min": 30, "poll_s": 0.5, "gpus_per_node": 0}
    grid = write_grid(tmp_path, data_root, TWO, launcher=launcher)
    out = tmp_path / "out"
    assert cli.main(["ablate", str(grid), "--out", str(out), "--launcher", "submitit"]) == 0
    doc = read_json(out / "ablation.json")
    assert doc["failed"] == [] and [r["trained"] for r in doc["runs"]] == [True, True]
    assert len(list((out / ".submitit").glob("*_result.pkl"))) == 2
    assert "as job" in (out / "ablation.log").read_text()
    assert [(c["variant"], c["metric"]) for c in doc["comparisons"]][0] == ("SGNet", "epe")
    forbid_training(monkeypatch)  # the finished jobs are reused without submitting any
    again = run_grid(grid, out, launcher="submitit", verbose=False)
    assert [r["trained"] for r in again["runs"]] == [False, False]


class InProcessJob:
    """A stand-in for a submitit job: runs the job function at once, in this process."""

    def __init__(self, fn, spec, job_id):
        self.job_id = job_id
        self.state = "COMPLETED"
        self._result = fn(spec)

    def done(self):
        return True

    def results(self):
        return [self._result]

    def cancel(self, check=True):
        pass


class InProcessExecutor:
    def __init__(self):
        self.submitted = 0

    def submit(self, fn, spec):
        self.submitted += 1
        return InProcessJob(fn, spec, str(self.submitted))


@pytest.mark.skipif(not hasattr(signal, "SIGUSR2"), reason="POSIX only")
def test_a_preempted_job_is_submitted_again_and_continues_from_its_checkpoint(
    tmp_path, data_root, monkeypatch
):
    """Slurm's time-limit warning (SIGUSR2) arrives in step 2 of the first job: the run stops
    after that step with a checkpoint, the launcher submits it again, the second job resumes
    at step 2 and finishes; the table has the run as one finished run."""
    grid_path = write_grid(tmp_path, data_root, [{"name": "SGNet"}], max_steps=3)
    out = tmp_path / "out"
    real_step, calls = Trainer.run_step, []

    def warned_in_step_2(self, batches):
        calls.append(self.state.step)
        if self.state.step == 1 and calls.count(1) == 1:
            os.kill(os.getpid(), signal.SIGUSR2)
        return real_step(self, batches)

    monkeypatch.setattr(Trainer, "run_step", warned_in_step_2)
    executor = InProcessExecutor()
    settings = LauncherSpec(cluster="local", poll_s=0.01, max_requeues=1)
    launcher = SubmititLauncher(settings, out / ".submitit", executor=executor)
    doc = run_grid(grid_path, out, launcher=launcher, verbose=False)
    assert executor.submitted == 2
    assert doc["failed"] == [] and doc["runs"][0]["status"] == "finished"
    assert doc["runs"][0]["start_step"] == 2 and doc["runs"][0]["steps"] == 3
    assert calls == [0, 1, 2]  # step 2 was trained once: the second job resumed after it
    log = (out / "ablation.log").read_text()
    assert "was stopped (pre-empted or at its time limit): submitted again, 1 of 1" in log


def test_submitit_parameters_and_job_outside_submitit(tmp_path, data_root):
    spec = LauncherSpec(
        partition="gpu", account="lab", gpus_per_node=4, nodes=2, timeout_min=600,
        mem_gb=64, slurm_additional_parameters={"qos": "high"}, setup=["module load cuda"],
    )  # fmt: skip
    params = submitit_parameters(spec, "ablate-x")
    assert params["slurm_partition"] == "gpu" and params["slurm_account"] == "lab"
    assert params["gpus_per_node"] == 4 and params["tasks_per_node"] == 4  # a rank per GPU
    assert params["nodes"] == 2 and params["timeout_min"] == 600 and params["mem_gb"] == 64
    assert params["slurm_additional_parameters"] == {"qos": "high"}
    assert params["slurm_setup"][-1] == "module load cuda"
    assert params["slurm_setup"][0].startswith("export PYTHONPATH=")
    assert "cpus_per_task" not in params  # 0: the cluster's default
    # the job callable runs a cell outside any submitit job too (one task)
    grid = load_grid(write_grid(tmp_path, data_root, [{"name": "SGNet"}], max_steps=1))
    cell = make_cell(grid, grid.variants[0], 0, tmp_path / "out")
    record = CellJob()(cell.to_spec())
    assert record["status"] == "finished" and record["steps"] == 1
    assert CellJob().checkpoint(cell.to_spec()).args == (cell.to_spec(),)


def test_launcher_settings_from_the_grid_and_the_command_line(tmp_path, data_root, capsys):
    grid = write_grid(tmp_path, data_root, TWO, launcher={"partition": "a", "timeout_min": 5})
    loaded = load_grid(grid)
    assert loaded.launcher.partition == "a" and loaded.launcher.timeout_min == 5
    assert loaded.reference == "Baseline"
    bad = write_grid(tmp_path / "bad", data_root, TWO, launcher={"partitoin": "a"})
    assert cli.main(["ablate", str(bad)]) == 2
    assert "unknown key 'launcher.partitoin'" in capsys.readouterr().err
    bad = write_grid(tmp_path / "bad2", data_root, TWO, reference="Nope")
    assert cli.main(["ablate", str(bad)]) == 2
    assert "'Nope' is not a variant of the grid: Baseline, SGNet" in capsys.readouterr().err
    out = tmp_path / "o"
    assert cli.main(["ablate", str(grid), "--out", str(out), "--reference", "X"]) == 2
    assert "--reference 'X' is not a variant" in capsys.readouterr().err
