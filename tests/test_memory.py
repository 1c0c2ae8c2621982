"""The memory budget reads the tightest of MemAvailable, RLIMIT_AS and the cgroup's limit,
so a run under ``ulimit -v`` or in a container is refused in one line, not killed."""

import os
import resource
import subprocess
import sys

import pytest
from script_loader import load_script

from mad3pg import memory
from mad3pg.env.tracking import TrackingEnv, step_memory_bytes


def _fake(tmp_path, monkeypatch, *, meminfo_kb: int, cgroup: str, files: dict[str, str]):
    tmp_path = tmp_path / str(len(list(tmp_path.iterdir())))  # a fresh machine each call
    proc, root = tmp_path / "proc", tmp_path / "cgroup"
    (proc / "self").mkdir(parents=True)
    (proc / "meminfo").write_text(f"MemTotal: 99999999 kB\nMemAvailable: {meminfo_kb} kB\n")
    (proc / "self" / "cgroup").write_text(cgroup)
    for name, text in files.items():
        (root / name).parent.mkdir(parents=True, exist_ok=True)
        (root / name).write_text(text)
    monkeypatch.setattr(memory, "PROC", proc)
    monkeypatch.setattr(memory, "CGROUP", root)
    monkeypatch.setattr(memory, "_address_space_left", lambda: None)


def test_a_cgroup_v2_limit_binds_below_the_free_memory(tmp_path, monkeypatch):
    files = {"job/memory.max": str(3 << 30), "job/memory.current": str(1 << 30)}
    _fake(tmp_path, monkeypatch, meminfo_kb=8 << 20, cgroup="0::/job\n", files=files)
    assert memory.available_memory() == 2 << 30  # 3 GiB limit − 1 GiB used, not 8 GiB free


def test_a_cgroup_v1_limit_and_no_limit(tmp_path, monkeypatch):
    files = {"memory/box/memory.limit_in_bytes": str(5 << 30),
             "memory/box/memory.usage_in_bytes": str(4 << 30)}  # fmt: skip
    _fake(tmp_path, monkeypatch, meminfo_kb=8 << 20, cgroup="4:memory:/box\n1:cpu:/\n", files=files)
    assert memory.available_memory() == 1 << 30
    unlimited = {"memory/box/memory.limit_in_bytes": "9223372036854771712",
                 "memory/box/memory.usage_in_bytes": str(4 << 30)}  # fmt: skip
    _fake(tmp_path, monkeypatch, meminfo_kb=8 << 20, cgroup="4:memory:/box\n", files=unlimited)
    assert memory.available_memory() == 8 << 30  # "no limit": the free memory binds
    v2 = {"memory.max": "max", "memory.current": "0"}  # a container sees only its own root
    _fake(tmp_path, monkeypatch, meminfo_kb=7 << 20, cgroup="0::/elsewhere\n", files=v2)
    assert memory.available_memory() == 7 << 30


LIMITED = (
    "import resource, sys\n"
    "from mad3pg import memory\n"
    "from mad3pg.cli import main\n"
    "status = (memory.PROC / 'self' / 'status').read_text().splitlines()\n"
    "mapped = next(int(l.split()[1]) * 1024 for l in status if l.startswith('VmSize:'))\n"
    "resource.setrlimit(resource.RLIMIT_AS, (mapped + ({mb} << 20), resource.RLIM_INFINITY))\n"
)


def test_an_address_space_limit_binds():
    script = LIMITED.format(mb=300) + "print(memory.available_memory())"
    out = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True)
    assert out.returncode == 0, out.stderr
    assert 250 << 20 < int(out.stdout) <= 300 << 20  # the 300 MB left of the address space


@pytest.mark.skipif(resource.getrlimit(resource.RLIMIT_AS)[0] != resource.RLIM_INFINITY,
                    reason="runs under its own address-space limit")  # fmt: skip
def test_a_run_under_ulimit_v_is_refused_in_one_line(tmp_path):
    # the paper's 25,000 episodes fill a replay of 2.5 million transitions (4.6 GiB here)
    script = LIMITED.format(mb=600) + (
        f"sys.exit(main(['train', '--buffer-size', '30000000', '--out', "
        f"{str(tmp_path / 'run')!r}]))"
    )
    out = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True)
    assert out.returncode == 2, out.stderr[-2000:]
    (line,) = out.stderr.strip().splitlines()
    assert line.startswith("mad3pg train: error:") and "GiB available" in line
    assert not (tmp_path / "run").exists()


def test_the_env_memory_estimate_is_within_2x_of_the_measured_peak():
    """Issue 25 §2.1: small cases here; N = 1000 in benchmarks/results/env_memory.md."""
    bench = load_script("benchmarks/env_memory.py")
    for case in bench.QUICK:  # N = 3 and 100, with and without contacts
        row = bench.measure(*case)
        assert 0.5 <= row["ratio"] <= 2.0, row
    # it once charged each agent N slots: this batch was refused as needing 134 GiB
    env = TrackingEnv("chain-1000", num_envs=3000, contacts=False)
    assert step_memory_bytes(1000, env.obs_dim, 3000, False) < 2**30


FAULTS = """
import resource, torch
import mad3pg  # keeps freed memory unless MAD3PG_KEEP_FREED_MEMORY=0
def faults():
    return resource.getrusage(resource.RUSAGE_SELF).ru_minflt
torch.ones(16 << 20)  # 64 MiB, made and freed once first
before = faults()
for _ in range(10):
    torch.ones(16 << 20)
print(faults() - before)
"""


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="glibc's malloc")
def test_freed_memory_is_reused_not_faulted_in_again():
    def faults(setting: str | None) -> int:
        env = {k: v for k, v in os.environ.items() if k != "MAD3PG_KEEP_FREED_MEMORY"}
        env.update({"MAD3PG_KEEP_FREED_MEMORY": setting} if setting else {})
        out = subprocess.run([sys.executable, "-c", FAULTS], capture_output=True, text=True,
                             check=True, env=env)  # fmt: skip
        return int(out.stdout)

    assert memory.keep_freed_memory()
    pages = 10 * (64 << 20) // resource.getpagesize()
    assert faults("0") > pages / 2  # the default: each 64 MiB tensor, fresh pages
    assert faults(None) < pages / 4  # mostly the memory freed before, reused
