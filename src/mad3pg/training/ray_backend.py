"""The executor's Ray backend (extra ``mad3pg[ray]``): one Ray task per run, each declaring
its CPUs (its torch threads) and a GPU when the run's device is CUDA.

A run is a folder that resumes from its checkpoint, so a task whose worker dies (a killed
process, a lost node) is simply started again, up to ``retries`` times, and picks up where the
checkpoint left it. An exception raised by the run itself is not retried: it would fail again.

Every worker writes into the same output folder, so that folder must be on storage that all
nodes see (a network or cluster file system). Before any run starts, one probe task per node
reads a token the driver wrote there and writes one back; a node that cannot is named in the
error, and nothing runs.
"""

from __future__ import annotations

import os
import secrets
import socket
from pathlib import Path

from mad3pg.training.jobs import Progress, execute_job


class SharedStorageError(OSError):
    """A Ray worker cannot read or write the grid's output folder."""


def require_ray():
    try:
        import ray
    except ImportError:
        raise ImportError(
            "--backend ray needs Ray: pip install 'mad3pg[ray]' (or pip install 'ray>=2.9')"
        ) from None
    return ray


def run_on_ray(
    todo: list[tuple],
    progress: Progress,
    *,
    jobs: int,
    address: str | None,
    retries: int,
) -> None:
    """Run every task tuple of ``execute_runs`` as a Ray task and report each as it ends.
    ``address`` None: a local Ray instance of J × threads CPUs, shut down at the end; else
    connect to that cluster ("auto": the one this machine belongs to)."""
    ray = require_ray()
    threads = todo[0][3]
    started_here = not ray.is_initialized()
    if started_here:
        if address is None:
            # Ray runs its workers at nice 15, so any other load on this machine would starve
            # the runs; on a machine lent to the grid they should run at full priority.
            os.environ.setdefault("RAY_worker_niceness", "0")
            ray.init(num_cpus=jobs * threads, include_dashboard=False, log_to_driver=False)
        else:
            ray.init(address=address, log_to_driver=False)
    try:
        for folder in sorted({Path(task[0]).parent for task in todo}):
            check_shared_storage(folder)
        resources = ray.cluster_resources()
        gpu_runs = [Path(t[0]).name for t in todo if _uses_gpu(t)]
        if gpu_runs and not resources.get("GPU"):
            raise ValueError(
                f"{len(gpu_runs)} run(s) want a CUDA device but the Ray cluster has no GPU "
                f"(first: {gpu_runs[0]}); they would wait forever. Use --device cpu, or add "
                "GPU nodes"
            )
        progress.jobs = max(1, int(resources.get("CPU", 1)) // threads)
        execute = ray.remote(execute_job)
        pending = {}
        for task in todo:
            ref = execute.options(
                num_cpus=threads,
                num_gpus=1 if _uses_gpu(task) else 0,
                max_retries=retries,
                retry_exceptions=False,
                name=Path(task[0]).name,
            ).remote(*task)
            pending[ref] = Path(task[0]).name
        while pending:
            (ready,), _ = ray.wait(list(pending), num_returns=1)
            name = pending.pop(ready)
            try:
                progress.report(name, ray.get(ready))
            except ray.exceptions.RayTaskError as error:  # the run raised: report its cause
                progress.report(name, None, error.cause if error.cause else error)
            except ray.exceptions.RayError as error:  # workers died more than `retries` times
                progress.report(name, None, error)
    finally:
        if started_here:
            ray.shutdown()


def _uses_gpu(task: tuple) -> bool:
    return str(task[1].get("device", "cpu")).startswith("cuda")


def check_shared_storage(folder: Path) -> None:
    """Refuse a folder that some node's workers cannot read and write (see the module doc)."""
    ray = require_ray()
    from ray.util.scheduling_strategies import NodeAffinitySchedulingStrategy

    folder.mkdir(parents=True, exist_ok=True)
    token = secrets.token_hex(8)
    probe = _write_probe(folder, token)
    nodes = [
        node
        for node in ray.nodes()
        if node["Alive"] and node.get("Resources", {}).get("CPU", 0) > 0
    ]
    check = ray.remote(storage_problem)
    answers = ray.get(
        [
            check.options(
                num_cpus=0,
                scheduling_strategy=NodeAffinitySchedulingStrategy(node["NodeID"], soft=False),
            ).remote(str(probe), token)
            for node in nodes
        ]
    )
    probe.unlink(missing_ok=True)
    problems = [
        f"{node['NodeManagerAddress']}: {answer}" for node, answer in zip(nodes, answers) if answer
    ]
    if problems:
        raise SharedStorageError(
            f"Ray workers cannot use {folder}: {'; '.join(problems)}. Put --out on storage "
            "that every node mounts at the same path (NFS or a cluster file system; see "
            "docs/cluster.md)"
        )


def _write_probe(folder: Path, token: str) -> Path:
    probe = folder / f".storage-probe-{token}"
    probe.write_text(token)
    return probe


def storage_problem(probe: str, token: str) -> str:
    """On a worker: '' when it reads the driver's token at ``probe`` and can write beside it,
    else what went wrong."""
    path = Path(probe)
    try:
        seen = path.read_text()
    except OSError as error:
        return f"cannot read the driver's probe file ({error.strerror or error})"
    if seen != token:
        return "sees another file at the probe's path (not the driver's storage)"
    reply = path.with_name(f"{path.name}.{socket.gethostname()}.{os.getpid()}")
    try:
        reply.write_text(token)
        reply.unlink()
    except OSError as error:
        return f"cannot write there ({error.strerror or error})"
    return ""
