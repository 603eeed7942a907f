"""How a grid's runs are executed: in the runner's process, as parallel workers on this
machine, as torchrun jobs, or as Slurm jobs through submitit.

Every launcher gets the cells that still need work (:mod:`.cell`; the runner has already
reused the finished ones) and calls ``done(cell, record)`` in the runner's process as each
run ends, so the tables, the skipping of finished runs and the failure reporting are the same
whichever launcher ran them:

* :class:`InProcessLauncher` (``--launcher local --jobs 1``): :func:`~.cell.run_cell` in the
  runner's own process, one run after the other.
* :class:`ProcessPoolLauncher` (``--launcher local --jobs N``; ``--launcher torchrun``): N
  workers at once, each ``python -m semstereo ablate --run-cell <run_dir>/ablation_cell.json``
  (under torchrun: ``python -m torch.distributed.run --standalone --nproc_per_node=P -m
  semstereo ablate --run-cell ...``, a DDP job of P processes). A worker trains (or resumes),
  profiles and writes its record, exactly what the in-process runner does. With GPUs, each
  worker sees its own: ``CUDA_VISIBLE_DEVICES`` is one GPU (P GPUs under torchrun) of those the
  runner sees; on the CPU the runner splits the cores (``train.num_threads``).
* :class:`SubmititLauncher` (``--launcher submitit``): one Slurm job per run (submitit), the
  partition, GPUs, time and account from the grid's ``launcher:`` block or the command line.
  The runner waits for the jobs; a job that was pre-empted or hit its time limit stops at a
  step boundary with a checkpoint (SIGTERM / SIGUSR2, see :class:`~semstereo.engine.run.
  RunStatus`) and is submitted again, up to ``launcher.max_requeues`` times, continuing from
  that checkpoint.

Ctrl-C in the runner stops the workers the same way (each writes a checkpoint; submitit jobs
are cancelled, which signals them), then :class:`TrainingInterrupted` reaches the runner:
running the same command again continues every run from its checkpoint.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
import uuid
from collections import deque
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import torch

import semstereo
from semstereo.analysis.ablation.cell import (
    Cell,
    collect_record,
    execute_cell,
    failed_record,
    interrupted_record,
    plan,
    run_cell,
    write_spec,
)
from semstereo.analysis.ablation.grid import LauncherSpec
from semstereo.engine.run import TrainingInterrupted
from semstereo.errors import CommandError

Done = Callable[[Cell, dict], None]  # a run ended: its record
Announce = Callable[[Cell, str], None]  # a run starts: what is done with it
LAUNCHERS = ("local", "torchrun", "submitit")
WORKER_LOG = "ablation_worker.log"


class InProcessLauncher:
    """The runs one after the other in this process (``--launcher local --jobs 1``)."""

    same_machine = True

    def __init__(self, progress: bool = False) -> None:
        self.progress = progress

    def run(self, cells: Sequence[Cell], done: Done, announce: Announce) -> None:
        for cell in cells:
            announce(cell, plan(cell.run_dir))
            try:
                record = run_cell(cell, self.progress)
            except TrainingInterrupted:
                done(cell, interrupted_record(cell))
                raise
            except Exception as e:
                record = failed_record(cell, e)
            done(cell, record)


def package_root() -> Path:
    """The folder holding the ``semstereo`` package the runner imported."""
    return Path(semstereo.__file__).resolve().parents[1]


def worker_env(gpus: str | None = None) -> dict[str, str]:
    """The runner's environment for a worker: the same ``semstereo`` first on PYTHONPATH,
    and ``CUDA_VISIBLE_DEVICES`` when the worker gets its own GPUs."""
    env = dict(os.environ)
    root = str(package_root())
    env["PYTHONPATH"] = os.pathsep.join([root, *filter(None, [env.get("PYTHONPATH")])])
    if gpus is not None:
        env["CUDA_VISIBLE_DEVICES"] = gpus
    return env


def visible_gpus() -> list[str]:
    """The GPU ids this process may use (its ``CUDA_VISIBLE_DEVICES``, else all of them)."""
    count = torch.cuda.device_count()
    listed = os.environ.get("CUDA_VISIBLE_DEVICES")
    if listed is not None:
        ids = [g.strip() for g in listed.split(",") if g.strip()]
        return ids[:count] if count else []
    return [str(i) for i in range(count)]


class ProcessPoolLauncher:
    """``jobs`` workers at once on this machine: subprocesses, or torchrun jobs of
    ``nproc_per_run`` processes (``torchrun=True``). ``gpus``: one id list per worker slot
    (``CUDA_VISIBLE_DEVICES``), or None to run on the CPU."""

    same_machine = True

    def __init__(
        self,
        *,
        jobs: int,
        torchrun: bool = False,
        nproc_per_run: int = 1,
        gpus: Sequence[str] | None = None,
        poll_s: float = 0.5,
    ) -> None:
        if jobs < 1 or nproc_per_run < 1:
            raise CommandError(
                f"--jobs and --nproc-per-run must be >= 1, got {jobs}, {nproc_per_run}"
            )
        self.jobs = jobs
        self.torchrun = torchrun
        self.nproc = nproc_per_run
        self.slots = list(gpus) if gpus is not None else [None] * jobs
        self.poll_s = poll_s

    def command(self, spec: Path) -> list[str]:
        """The worker's command line for the cell spec ``spec``."""
        cell = ["-m", "semstereo", "ablate", "--run-cell", str(spec)]
        if not self.torchrun:
            return [sys.executable, *cell]
        launch = ["-m", "torch.distributed.run", "--standalone", f"--nproc_per_node={self.nproc}"]
        return [sys.executable, *launch, *cell]

    def _start(self, cell: Cell, slot: str | None, announce: Announce) -> tuple[Any, Any]:
        what = plan(cell.run_dir)
        cell.attempt = uuid.uuid4().hex
        spec = write_spec(cell)
        log = open(cell.run_dir / WORKER_LOG, "a", encoding="utf-8")  # noqa: SIM115
        log.write(f"--- {time.strftime('%Y-%m-%d %H:%M:%S')} {' '.join(self.command(spec))}\n")
        log.flush()
        where = f" on GPU {slot}" if slot is not None else ""
        announce(cell, f"{what}, in a worker{where} (log: {cell.run_dir / WORKER_LOG})")
        proc = subprocess.Popen(
            self.command(spec), env=worker_env(slot), stdout=log, stderr=subprocess.STDOUT
        )
        return proc, log

    def run(self, cells: Sequence[Cell], done: Done, announce: Announce) -> None:
        pending = deque(cells)
        running: dict[int, tuple[subprocess.Popen, Any, Cell]] = {}
        try:
            while pending or running:
                for i, slot in enumerate(self.slots):
                    if i not in running and pending:
                        cell = pending.popleft()
                        proc, log = self._start(cell, slot, announce)
                        running[i] = (proc, log, cell)
                for i, (proc, log, cell) in list(running.items()):
                    code = proc.poll()
                    if code is None:
                        continue
                    log.close()
                    del running[i]
                    done(cell, collect_record(cell, f"exited with status {code}"))
                time.sleep(self.poll_s)
        except KeyboardInterrupt:
            # Ctrl-C reached the workers too (one process group); make sure, then let each
            # finish its step and write its checkpoint before reporting them interrupted
            for proc, _, _ in running.values():
                if proc.poll() is None:
                    proc.send_signal(signal.SIGINT)
            for proc, log, cell in running.values():
                proc.wait()
                log.close()
                done(cell, collect_record(cell, f"exited with status {proc.returncode}"))
            raise TrainingInterrupted(
                "interrupted; the running workers wrote checkpoints"
            ) from None


# ------------------------------------------------------------------------------- submitit
class CellJob:
    """The callable a submitit job runs: one cell (:func:`~.cell.execute_cell`).

    With several tasks (``gpus_per_node`` x ``nodes`` > 1) each task is one DDP rank; the
    rank variables come from Slurm through ``submitit.helpers.TorchDistributedEnvironment``.
    ``checkpoint`` is submitit's requeue protocol for a signal that arrives outside the
    training loop (profiling, the final evaluation): the job is simply run again, which
    continues from the run's checkpoint or reuses its finished training.
    """

    def __call__(self, spec: dict[str, Any]) -> dict[str, Any]:
        import submitit

        try:
            env = submitit.JobEnvironment()
        except RuntimeError:  # called outside a submitit job (a test, a debugger): one task
            env = None
        if env is not None and env.num_tasks > 1:
            submitit.helpers.TorchDistributedEnvironment().export(set_cuda_visible_devices=False)
        return execute_cell(Cell.from_spec(spec, source="submitit job"))

    def checkpoint(self, spec: dict[str, Any]) -> Any:
        import submitit

        return submitit.helpers.DelayedSubmission(self, spec)


def _import_submitit() -> Any:
    try:
        import submitit
    except ImportError:
        raise CommandError(
            "--launcher submitit needs the submitit package: pip install 'semstereo[cluster]'"
        ) from None
    return submitit


def submitit_parameters(settings: LauncherSpec, name: str) -> dict[str, Any]:
    """``executor.update_parameters`` keywords of the grid's ``launcher`` block."""
    gpus = settings.gpus_per_node
    params: dict[str, Any] = {
        "name": name,
        "timeout_min": settings.timeout_min,
        "nodes": settings.nodes,
        "gpus_per_node": gpus,
        "tasks_per_node": max(1, gpus),  # one DDP rank per GPU
    }
    if settings.cpus_per_task:
        params["cpus_per_task"] = settings.cpus_per_task
    if settings.mem_gb:
        params["mem_gb"] = settings.mem_gb
    setup = [f"export PYTHONPATH={package_root()}${{PYTHONPATH:+:$PYTHONPATH}}", *settings.setup]
    if settings.cluster == "slurm":
        if settings.partition:
            params["slurm_partition"] = settings.partition
        if settings.account:
            params["slurm_account"] = settings.account
        if settings.slurm_additional_parameters:
            params["slurm_additional_parameters"] = dict(settings.slurm_additional_parameters)
        params["slurm_setup"] = setup
    else:
        params["local_setup"] = setup
    return params


class SubmititLauncher:
    """One submitit job per run; waits for them and submits pre-empted ones again.

    ``jobs``: at most this many jobs queued or running at once (0: all). ``executor``: a
    submitit executor to use instead of ``AutoExecutor(folder, cluster=settings.cluster)``.
    """

    same_machine = False

    def __init__(
        self,
        settings: LauncherSpec,
        folder: Path,
        *,
        name: str = "ablate",
        jobs: int = 0,
        executor: Any = None,
    ) -> None:
        self.settings = settings
        self.folder = Path(folder)
        self.name = name
        self.jobs = jobs
        self.executor = executor

    def _executor(self) -> Any:
        if self.executor is None:
            submitit = _import_submitit()
            self.executor = submitit.AutoExecutor(folder=self.folder, cluster=self.settings.cluster)
            self.executor.update_parameters(**submitit_parameters(self.settings, self.name))
        return self.executor

    def _submit(self, cell: Cell, announce: Announce) -> Any:
        what = plan(cell.run_dir)
        cell.attempt = uuid.uuid4().hex
        write_spec(cell)  # for the record; the job gets the spec itself
        job = self._executor().submit(CellJob(), cell.to_spec())
        announce(cell, f"{what}, as job {job.job_id}")
        return job

    def _outcome(self, job: Any, cell: Cell) -> dict[str, Any]:
        try:
            record = job.results()[0]
        except Exception as e:  # the job died: killed, a node failure, out of memory
            state = str(getattr(job, "state", "unknown"))
            if state.upper().startswith(("PREEMPTED", "NODE_FAIL", "TIMEOUT")):
                return {**interrupted_record(cell), "job_state": state}
            return collect_record(cell, f"(job {job.job_id}, {state}) ended: {e}")
        if isinstance(record, dict) and record.get("status"):
            return {k: v for k, v in record.items() if k != "attempt"}
        return collect_record(cell, f"(job {job.job_id}) returned {record!r}")

    def run(self, cells: Sequence[Cell], done: Done, announce: Announce) -> None:
        pending = deque(cells)
        running: dict[str, tuple[Any, Cell]] = {}
        requeues: dict[str, int] = {}
        cap = self.jobs if self.jobs > 0 else len(cells)
        try:
            while pending or running:
                while pending and len(running) < cap:
                    cell = pending.popleft()
                    running[cell.rel_dir] = (self._submit(cell, announce), cell)
                for key, (job, cell) in list(running.items()):
                    if not job.done():
                        continue
                    del running[key]
                    record = self._outcome(job, cell)
                    n = requeues.get(key, 0)
                    if record["status"] == "interrupted" and n < self.settings.max_requeues:
                        requeues[key] = n + 1
                        announce(cell, f"job {job.job_id} was stopped (pre-empted or at its "
                                       f"time limit): submitted again, {n + 1} of "
                                       f"{self.settings.max_requeues}")  # fmt: skip
                        running[key] = (self._submit(cell, announce), cell)
                        continue
                    done(cell, record)
                if running:
                    time.sleep(self.settings.poll_s)
        except KeyboardInterrupt:
            for job, cell in running.values():
                announce(cell, f"cancelling job {job.job_id} (it writes a checkpoint)")
                job.cancel(check=False)
                done(cell, interrupted_record(cell))
            raise TrainingInterrupted("interrupted; the jobs were cancelled") from None
