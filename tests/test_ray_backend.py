"""The Ray backend of ``reproduce``/``sweep``: the same grid through both backends gives the
same run folders and numbers; a worker killed mid-run is retried and resumes; a folder the
workers cannot use is refused before anything runs. One local Ray instance of 2 CPUs serves
the whole module."""

import json
import os
import signal
import sys
import threading
import time
from pathlib import Path

import pytest

ray = pytest.importorskip("ray")

from mad3pg.cli import main  # noqa: E402
from mad3pg.sweep import load_sweep  # noqa: E402
from mad3pg.training import ray_backend, run_name, train  # noqa: E402
from mad3pg.training.config import config_from_options  # noqa: E402
from mad3pg.training.executor import RunsFailedError, execute_runs  # noqa: E402
from mad3pg.training.jobs import Progress  # noqa: E402

SMOKE = Path(__file__).parents[1] / "examples" / "sweep_smoke.yaml"


@pytest.fixture(scope="module")
def local_ray():
    niceness = os.environ.setdefault("RAY_worker_niceness", "0")  # as run_on_ray's own instance
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    yield
    ray.shutdown()
    if niceness == "0":
        os.environ.pop("RAY_worker_niceness", None)


def results(out: Path) -> dict[str, dict]:
    """Each finished run's eval.json, the wall time left out."""
    found = {}
    for path in sorted((out / "runs").glob("*/eval.json")):
        found[path.parent.name] = {
            k: v for k, v in json.loads(path.read_text()).items() if k != "wall_seconds"
        }
    return found


def test_the_same_sweep_through_both_backends_gives_the_same_runs(tmp_path, capsys, local_ray):
    assert main(["sweep", str(SMOKE), "--out", str(tmp_path / "local")]) == 0
    assert main(["sweep", str(SMOKE), "--out", str(tmp_path / "ray"), "--backend", "ray"]) == 0
    log = capsys.readouterr().out
    assert "4 to run, on Ray" in log and "[4 done, 0 running, 0 failed of 4]" in log
    local, on_ray = results(tmp_path / "local"), results(tmp_path / "ray")
    assert len(local) == 4 and set(local) == set(on_ray)
    assert local == on_ray  # the same metrics for the same seeds
    assert ray.is_initialized()  # a Ray instance the grid did not start is left running


def _kill_once_checkpointed(run_dir: Path, killed: list[int]) -> None:
    """Kill -9 the worker that trains ``run_dir`` (its pid is in the folder's lock file) once
    its first checkpoint is written."""
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline:
        lock, checkpoint = run_dir / ".lock", run_dir / "checkpoint.pt"
        if checkpoint.exists() and lock.exists():
            text = lock.read_text().strip()
            if text and int(text) != os.getpid():
                os.kill(int(text), signal.SIGKILL)
                killed.append(int(text))
                return
        time.sleep(0.02)


@pytest.mark.slow
def test_a_killed_worker_is_retried_the_run_resumes_and_a_rerun_trains_nothing(tmp_path, local_ray):
    options = {"algo": "ppo", "episodes": 160, "num_envs": 4, "checkpoint_every": 8,
               "eval_every": 80, "eval_episodes": 4, "final_eval_episodes": 4}  # fmt: skip
    config = config_from_options(options)
    run_dir = tmp_path / "ray" / "runs" / run_name(config)
    killed: list[int] = []
    killer = threading.Thread(target=_kill_once_checkpointed, args=(run_dir, killed))
    killer.start()
    lines: list[str] = []
    execute_runs({run_dir: config}, backend="ray", keep_checkpoints=True, log=lines.append)
    killer.join()
    assert killed, "the worker was never seen running"
    assert (run_dir / "eval.json").exists()

    # the resumed run ends where an uninterrupted one does
    reference = tmp_path / "local" / "runs" / run_name(config)
    execute_runs({reference: config}, keep_checkpoints=True, log=lambda line: None)
    assert results(tmp_path / "ray") == results(tmp_path / "local")

    again: list[str] = []
    rerun = execute_runs({run_dir: config}, backend="ray", keep_checkpoints=True, log=again.append)
    assert rerun == []
    assert again[-1].startswith("1 of 1 runs already finished; 0 to run")


def test_a_folder_the_workers_cannot_read_is_refused_before_any_run(
    tmp_path, monkeypatch, local_ray
):
    def probe_elsewhere(folder: Path, token: str) -> Path:  # the driver's file lands elsewhere
        (tmp_path / "elsewhere").mkdir(exist_ok=True)
        (tmp_path / "elsewhere" / "probe").write_text(token)
        return folder / ".storage-probe-missing"

    monkeypatch.setattr(ray_backend, "_write_probe", probe_elsewhere)
    runs = load_sweep(SMOKE).runs(tmp_path / "out")
    with pytest.raises(ray_backend.SharedStorageError, match="cannot read the driver's probe"):
        execute_runs(runs, backend="ray", log=lambda line: None)
    assert not any((tmp_path / "out" / "runs").iterdir())  # no run folder was started


def test_storage_problem_tells_what_a_worker_sees(tmp_path):
    probe = tmp_path / ".storage-probe-x"
    assert "cannot read" in ray_backend.storage_problem(str(probe), "x")
    probe.write_text("other")
    assert "another file" in ray_backend.storage_problem(str(probe), "x")
    probe.write_text("x")
    assert ray_backend.storage_problem(str(probe), "x") == ""
    assert sorted(p.name for p in tmp_path.iterdir()) == [".storage-probe-x"]  # reply removed


def test_a_run_that_raises_is_reported_failed_not_retried(tmp_path, local_ray):
    config = config_from_options(
        {"algo": "ppo", "episodes": 8, "num_envs": 4, "checkpoint_every": 4}
    )
    run_dir = tmp_path / "runs" / run_name(config)
    train(config, run_dir, progress=False, stop_after_episodes=4)
    checkpoint = run_dir / "checkpoint.pt"
    checkpoint.write_bytes(checkpoint.read_bytes()[:-8])  # damaged: the resume refuses it
    lines: list[str] = []
    with pytest.raises(RunsFailedError, match="1 run"):
        execute_runs({run_dir: config}, backend="ray", log=lines.append)
    assert "failed: RunFileError" in lines[-1] and "checkpoint" in lines[-1]


def test_a_gpu_grid_on_a_cluster_without_gpus_is_refused(tmp_path, local_ray):
    config = config_from_options({"algo": "ppo", "episodes": 8, "num_envs": 4})
    run_dir = tmp_path / "runs" / run_name(config)
    task = (str(run_dir), {**config.to_dict(), "device": "cuda"}, "new", 1, False)
    with pytest.raises(ValueError, match="no GPU"):
        ray_backend.run_on_ray([task], Progress(1, 1, print), jobs=1, address=None, retries=0)
    assert not run_dir.exists()


def test_backend_options_are_checked(tmp_path, monkeypatch, capsys):
    with pytest.raises(ValueError, match="unknown backend 'slurm'"):
        execute_runs({}, backend="slurm")
    assert main(["sweep", str(SMOKE), "--out", str(tmp_path / "o"), "--ray-address", "auto"]) == 2
    assert "--ray-address needs --backend ray" in capsys.readouterr().err
    monkeypatch.setitem(sys.modules, "ray", None)  # as if the extra were not installed
    with pytest.raises(ImportError, match=r"pip install 'mad3pg\[ray\]'"):
        execute_runs({}, backend="ray")
    assert main(["sweep", str(SMOKE), "--out", str(tmp_path / "o"), "--backend", "ray"]) == 2
    assert "needs Ray: pip install 'mad3pg[ray]'" in capsys.readouterr().err
    assert not (tmp_path / "o").exists()


@pytest.mark.slow
def test_reproduce_runs_through_the_cli_on_ray(tmp_path, capsys, local_ray):
    out = tmp_path / "repro"
    args = ["reproduce", "table3", "--preset", "tiny", "--out", str(out), "--backend", "ray"]
    assert main(args) == 0
    assert "7 to run, on Ray" in capsys.readouterr().out  # the five methods and two yardsticks
    assert len(results(out)) == 7 and (out / "report.md").exists()
    invocation = json.loads((out / "reproduction.json").read_text())["invocations"][-1]
    assert invocation["backend"] == "ray" and invocation["runs_trained"] == 7


@pytest.mark.parametrize(
    ("address", "message"),
    [("127.0.0.1:1", "cannot reach a Ray cluster at 127.0.0.1:1"), ("nohost", "HOST:PORT")],
)
def test_an_unreachable_or_malformed_cluster_address_is_refused_at_once(
    tmp_path, capsys, address, message
):  # fmt: skip
    out = tmp_path / "repro"
    args = ["reproduce", "table3", "--preset", "tiny", "--out", str(out), "--backend", "ray"]
    started = time.perf_counter()
    assert main([*args, "--ray-address", address]) == 2
    assert time.perf_counter() - started < 30  # ray.init there waits for minutes (issue 25)
    err = capsys.readouterr().err
    assert message in err and len(err.strip().splitlines()) == 1
    assert not out.exists()
