"""Campaigns on Dask (gcs_tools campaign): the same rows on one worker, on two, and on a real
``dask scheduler`` with two ``dask worker`` processes on loopback; a campaign interrupted and
started again flies only what is missing; a worker killed with SIGKILL costs only its chunk's
retry. Every run writes its rows to Parquet, read back here with pyarrow."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
from pathlib import Path

import numpy as np
import psutil
import pyarrow.parquet as pq
import pytest

from gcs_tools.campaign import load_campaign, run
from tests.support import ROOT

SMALL = """
[campaign]
count = 4
duration_s = 6.0
seed = 9
chunk = 2
[dispersion]
mass_rel = 0.05
wind_max_m_s = 2.0
motor_fail_prob = 0.5
motor_fail_window_s = [3, 5]
cg_offset_m = 0.005
motor_tau_rel = 0.1
sensor_noise_scale = [0.5, 1.5]
gust_prob = 0.5
gust_max_m_s = 4.0
gust_window_s = [1, 4]
gust_duration_s = 1.0
[sweep]
CTL_DOB_T = [0.25, 1.0]
"""
# long enough that a run can be caught mid-way: 8 chunks of 2 × 8 s of flight each
LONGER = SMALL.replace("count = 4", "count = 8").replace("duration_s = 6.0", "duration_s = 8.0")


def _file(tmp_path: Path, text: str) -> Path:
    f = tmp_path / "c.toml"
    f.write_text(text)
    return f


def _rows(path: Path) -> dict:
    return pq.read_table(path).to_pydict()


def _assert_same(a: dict, b: dict) -> None:
    """Column by column, bit for bit (NaN equal to NaN)."""
    assert list(a) == list(b)
    for k in a:
        np.testing.assert_array_equal(np.array(a[k]), np.array(b[k]), err_msg=k)


@pytest.fixture(scope="module")
def one_worker(tmp_path_factory):
    d = tmp_path_factory.mktemp("one")
    return _rows(run(load_campaign(_file(d, SMALL)), d / "out", workers=1, show_progress=False, say=lambda s: None))


def test_rows_are_one_per_flight_with_inputs_and_outcomes(one_worker):
    rows = one_worker
    assert sorted(zip(rows["point"], rows["flight"], strict=True)) == [(p, f) for p in (0, 1) for f in range(4)]
    assert set(rows["CTL_DOB_T"]) == {0.25, 1.0}
    assert len(set(rows["mass_kg"])) == 8  # every flight its own draw
    assert sum(1 for t in rows["motor_fail_s"] if t == t) >= 1  # (NaN: no failure) some drew a failure
    assert all(e == e for e in rows["final_error_m"])
    # the physical dispersions, one draw a flight, and the energy each used
    for name in ("cg_fwd_m", "cg_right_m", "motor_tau_s", "noise_scale"):
        assert len(set(rows[name])) == 8, name
    assert 1 <= sum(1 for t in rows["gust_s"] if t == t) <= 7  # about half drew a gust
    assert all(e > 0 for e in rows["energy_wh"])


def test_two_local_workers_give_the_same_rows(tmp_path, one_worker):
    rows = _rows(run(load_campaign(_file(tmp_path, SMALL)), tmp_path / "out", workers=2, show_progress=False,
                     say=lambda s: None))
    _assert_same(rows, one_worker)


def test_a_real_dask_scheduler_and_two_workers_give_the_same_rows(tmp_path, one_worker):
    bin_dir = Path(sys.executable).parent
    sched_file = tmp_path / "scheduler.json"
    sched = subprocess.Popen([str(bin_dir / "dask"), "scheduler", "--host", "127.0.0.1", "--port", "0",
                              "--no-dashboard", "--scheduler-file", str(sched_file)],
                             stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    workers = []
    try:
        # the scheduler writes its address to the file once it listens
        line = ""
        while not sched_file.exists() or not sched_file.read_text().strip():
            line = sched.stderr.readline()
            assert line or sched.poll() is None, "dask scheduler exited"
        address = json.loads(sched_file.read_text())["address"]
        for _ in range(2):
            workers.append(subprocess.Popen([str(bin_dir / "dask"), "worker", "--scheduler-file", str(sched_file),
                                             "--nthreads", "1", "--no-dashboard", "--host", "127.0.0.1"],
                                            cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL))
        r = subprocess.run([sys.executable, "-m", "gcs_tools", "campaign", str(_file(tmp_path, SMALL)),
                            "--out", str(tmp_path / "out"), "--scheduler", address, "--quiet"],
                           cwd=ROOT, capture_output=True, text=True, timeout=300)
        assert r.returncode == 0, r.stderr
        assert address in r.stdout
    finally:
        for p in [*workers, sched]:
            p.terminate()
        for p in [*workers, sched]:
            try:
                p.wait(timeout=20)
            except subprocess.TimeoutExpired:
                p.kill()
    _assert_same(_rows(tmp_path / "out" / "flights.parquet"), one_worker)


def _start_cli(f: Path, out: Path) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "gcs_tools", "campaign", str(f), "--out", str(out), "--quiet"],
                            cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def _wait_for_chunks(proc: subprocess.Popen, out: Path, k: int) -> None:
    """Until k chunk files exist (a filesystem event of the campaign, polled; the process must still run)."""
    import time

    while len(list((out / "chunks").glob("p*.parquet"))) < k if (out / "chunks").exists() else True:
        assert proc.poll() is None, proc.communicate()
        time.sleep(0.1)  # polling another process's files, not standing in for synchronisation


def test_an_interrupted_campaign_resumes_without_flying_done_chunks_again(tmp_path):
    f, out = _file(tmp_path, LONGER), tmp_path / "out"
    proc = _start_cli(f, out)
    _wait_for_chunks(proc, out, 1)
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 130, err
    assert "start it again with the same --out" in err and "Traceback" not in err
    done = {p.name: p.stat().st_mtime_ns for p in (out / "chunks").glob("p*.parquet")}
    assert 1 <= len(done) < 8
    again = subprocess.run([sys.executable, "-m", "gcs_tools", "campaign", str(f), "--out", str(out), "--quiet"],
                           cwd=ROOT, capture_output=True, text=True, timeout=600)
    assert again.returncode == 0, again.stderr
    assert f"resuming: {len(done)} of 8 chunks already done" in again.stdout
    assert {n: (out / "chunks" / n).stat().st_mtime_ns for n in done} == done  # not flown again
    rows = _rows(out / "flights.parquet")
    assert sorted(zip(rows["point"], rows["flight"], strict=True)) == [(p, i) for p in (0, 1) for i in range(8)]


def test_a_worker_killed_mid_campaign_costs_only_a_retry(tmp_path):
    f, out = _file(tmp_path, LONGER), tmp_path / "out"
    proc = _start_cli(f, out)
    _wait_for_chunks(proc, out, 1)
    # the local cluster's worker processes are forked from the campaign: its children with its command line
    me = psutil.Process(proc.pid)
    workers = [p for p in me.children(recursive=True) if p.cmdline() == me.cmdline()]
    assert workers, [p.cmdline() for p in me.children(recursive=True)]
    os.kill(workers[0].pid, signal.SIGKILL)
    _, err = proc.communicate(timeout=600)
    assert proc.returncode == 0, err
    rows = _rows(out / "flights.parquet")
    assert sorted(zip(rows["point"], rows["flight"], strict=True)) == [(p, i) for p in (0, 1) for i in range(8)]
