"""``daq sweep`` on real Dask clusters: the default local cluster, an external scheduler and
worker started here by hand (``dask scheduler``, ``dask worker`` on 127.0.0.1, over TLS
with a certificate made here), and Ctrl-C of a real ``daq sweep`` process. Cluster
start-up is slow, so the module shares one external cluster and one local-cluster run."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from collections.abc import Callable, Iterator
from pathlib import Path

import pandas as pd
import pytest

from daq.campaign.sweep import SweepStore, load_sweep
from tests.support import (
    TINY_SWEEP,
    CliResult,
    assert_one_clear_line,
    default_sigint,
    run_tiny_sweep,
    sweep_results,
)

pytestmark = pytest.mark.slow  # Dask clusters start in seconds each: the whole module is slow.

DASK = str(Path(sys.executable).with_name("dask"))
DAQ = str(Path(sys.executable).with_name("daq"))

PLAN = TINY_SWEEP


def wait_for(condition: Callable[[], bool], timeout_s: float, what: str) -> None:
    deadline = time.monotonic() + timeout_s
    while not condition():
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out after {timeout_s:g} s waiting for {what}")
        time.sleep(0.1)


def write_credentials(folder: Path) -> Path:
    """A new self-signed certificate and its key as PEM files in ``folder`` (the one
    certificate is the CA too, as in ``Security.temporary()``), and a security file naming
    them; returns the security file."""
    from distributed import Security

    made = Security.temporary()
    folder.mkdir(parents=True, exist_ok=True)
    (folder / "cert.pem").write_text(made.tls_client_cert)
    key = folder / "key.pem"
    key.touch(mode=0o600)
    key.write_text(made.tls_client_key)
    security = folder / "security.toml"
    security.write_text(
        'tls_ca_file = "cert.pem"\ntls_client_cert = "cert.pem"\ntls_client_key = "key.pem"\n'
    )
    return security


@pytest.fixture(scope="module")
def credentials(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The external cluster's security file: its scheduler, worker and clients share one
    certificate."""
    return write_credentials(tmp_path_factory.mktemp("tls"))


@pytest.fixture(scope="module")
def scheduler(tmp_path_factory: pytest.TempPathFactory, credentials: Path) -> Iterator[str]:
    """A scheduler and one single-threaded worker, started as separate processes, speaking
    TLS with :func:`credentials`' certificate."""
    tls = [
        "--tls-ca-file",
        str(credentials.with_name("cert.pem")),
        "--tls-cert",
        str(credentials.with_name("cert.pem")),
        "--tls-key",
        str(credentials.with_name("key.pem")),
    ]
    folder = tmp_path_factory.mktemp("dask")
    scheduler_file = folder / "scheduler.json"
    log = (folder / "dask.log").open("w")
    common = {"stdout": log, "stderr": subprocess.STDOUT, "start_new_session": True}
    processes = [
        subprocess.Popen(
            [
                DASK,
                "scheduler",
                "--host",
                "127.0.0.1",
                "--port",
                "0",
                "--no-dashboard",
                "--scheduler-file",
                str(scheduler_file),
                "--dashboard-address",
                "127.0.0.1:0",
                "--protocol",
                "tls",
                *tls,
            ],
            **common,  # type: ignore[call-overload]
        )
    ]
    try:
        wait_for(scheduler_file.exists, 90, "the scheduler file")
        import json

        address = json.loads(scheduler_file.read_text())["address"]
        assert address.startswith("tls://127.0.0.1:")
        processes.append(
            subprocess.Popen(
                [
                    DASK,
                    "worker",
                    address,
                    "--nworkers",
                    "1",
                    "--nthreads",
                    "1",
                    "--host",
                    "127.0.0.1",
                    "--no-dashboard",
                    "--memory-limit",
                    "2GiB",
                    *tls,
                ],
                **common,  # type: ignore[call-overload]
            )
        )
        from distributed import Client, Security

        from daq.campaign.sweep import read_security

        security = Security(require_encryption=True, **read_security(credentials))
        with Client(address, security=security, timeout="60s") as client:
            client.wait_for_workers(1, timeout=120)
        yield address
    finally:
        for process in reversed(processes):
            process.terminate()
        for process in processes:
            try:
                process.wait(timeout=30)
            except subprocess.TimeoutExpired:
                process.kill()
                process.wait()
        log.close()


@pytest.fixture(scope="module")
def external(scheduler: str, credentials: Path) -> list[str]:
    """``daq sweep``'s options for the external cluster."""
    return ["--scheduler", scheduler, "--security", str(credentials)]


@pytest.fixture(scope="module")
def plan_file(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("plan") / "tiny.toml"
    path.write_text(PLAN)
    return path


@pytest.fixture(scope="module")
def inline_table(tmp_path_factory: pytest.TempPathFactory) -> pd.DataFrame:
    """The same plan run in this process: what every cluster must reproduce."""
    return load_sweep(run_tiny_sweep(tmp_path_factory.mktemp("inline") / "sweep"))


def test_the_default_local_cluster_writes_the_table_and_the_heat_map(
    tmp_path: Path,
    plan_file: Path,
    inline_table: pd.DataFrame,
    cli: Callable[..., CliResult],
) -> None:
    out = tmp_path / "sweep"
    result = cli("sweep", plan_file, "--out", out)  # a local cluster of 2 worker processes
    assert result.code == 0, result.err
    assert "12 points run, 0 already done, 0 did not succeed" in result.out
    frame = load_sweep(out)
    assert len(frame) == 12 and set(frame["outcome"]) == {"success"}
    assert frame.attrs["sweep"]["runs"][0]["executor"]["kind"] == "dask"
    assert frame.attrs["sweep"]["runs"][0]["executor"]["scheduler"].startswith("tls://127.0.0.1:")
    assert frame.attrs["sweep"]["runs"][0]["executor"]["workers"] == 2
    assert frame["worker"].nunique() >= 1
    assert frame["beta"].notna().all()
    pd.testing.assert_frame_equal(sweep_results(frame), sweep_results(inline_table))
    assert list((out / "parts").glob("*.parquet"))

    picture = tmp_path / "map.png"
    plotted = cli("plot", out, "--out", picture)
    assert plotted.code == 0, plotted.err
    assert "heat map of 12 trials over kp, ki" in plotted.out
    assert picture.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    svg = tmp_path / "map.svg"
    assert cli("plot", out, "--out", svg).code == 0
    assert 'id="beta-contour' in svg.read_text()  # β crosses 1 between K_P 0.5 and 4


def test_the_local_cluster_speaks_tls_on_loopback_and_refuses_anyone_without_its_keys() -> None:
    import asyncio

    import psutil
    from distributed import Client, Security
    from distributed.comm.core import CommClosedError, connect

    from daq.cli.sweep import _Cluster

    with _Cluster(1, None, None) as executor:
        client = executor.client
        assert client.submit(sum, [1, 2]).result(timeout=120) == 3
        address = client.scheduler.address
        (worker,) = client.scheduler_info()["workers"]
        assert address.startswith("tls://127.0.0.1:") and worker.startswith("tls://127.0.0.1:")
        here = psutil.Process()
        listening = {
            connection.laddr.ip
            for process in (here, *here.children(recursive=True))
            for connection in process.net_connections(kind="inet")
            if connection.status == psutil.CONN_LISTEN
        }
        assert listening == {"127.0.0.1"}
        # Another local user: plain TCP, or TLS with a certificate of their own.
        with pytest.raises(CommClosedError):
            Client(address.replace("tls://", "tcp://"), timeout="20s")
        with pytest.raises(OSError, match="TLS certificate does not match"):
            Client(address, security=Security.temporary(), timeout="20s")
        stranger = Security.temporary().get_connection_args("client")
        with pytest.raises(CommClosedError, match="TLS certificate does not match"):
            asyncio.run(connect(worker, timeout="20s", **stranger))
        assert client.submit(sum, [3, 4]).result(timeout=120) == 7  # still serving its own


def test_an_external_scheduler_gives_the_same_table(
    tmp_path: Path,
    plan_file: Path,
    scheduler: str,
    external: list[str],
    inline_table: pd.DataFrame,
    cli: Callable[..., CliResult],
) -> None:
    out = tmp_path / "sweep"
    result = cli("sweep", plan_file, "--out", out, *external)
    assert result.code == 0, result.err
    frame = load_sweep(out)
    run = frame.attrs["sweep"]["runs"][0]["executor"]
    assert run["scheduler"] == scheduler and run["workers"] == 1
    assert (
        frame["worker"].nunique() == 1 and not frame["worker"].str.endswith(f":{os.getpid()}").any()
    )
    pd.testing.assert_frame_equal(sweep_results(frame), sweep_results(inline_table))


def test_a_tls_scheduler_without_its_credentials_is_one_error_line(
    tmp_path: Path, plan_file: Path, scheduler: str, cli: Callable[..., CliResult]
) -> None:
    out = tmp_path / "s"
    none = cli("sweep", plan_file, "--out", out, "--scheduler", scheduler)
    assert_one_clear_line(none, f"--scheduler {scheduler} speaks TLS: give --security FILE")
    stranger = write_credentials(tmp_path / "stranger")
    wrong = cli("sweep", plan_file, "--out", out, "--scheduler", scheduler, "--security", stranger)
    assert_one_clear_line(wrong, f"cannot reach scheduler {scheduler}")
    assert not out.exists()


def test_a_scheduler_that_is_not_there_is_one_error_line(
    tmp_path: Path, plan_file: Path, cli: Callable[..., CliResult]
) -> None:
    result = cli("sweep", plan_file, "--out", tmp_path / "s", "--scheduler", "tcp://127.0.0.1:9")
    assert result.code == 1
    assert result.err.startswith("error: cannot reach scheduler tcp://127.0.0.1:9")
    assert result.err.count("\n") == 1 and not (tmp_path / "s").exists()


SLOW_PLAN = """
[trial]
controller = "svd-pi"
reference = "figure8"
duration_s = 20
[grid]
kp = [0.5, 1.0, 2.0, 4.0]
ki = [0.5, 1.0, 1.5, 3.0]
[random]
samples = 60
seed = { integers = [0, 1000000] }
[stability]
beta = "off"
"""
SLOW_POINTS = 16 * 60
"""Enough points that the sweep is still running when it is stopped: a point is a few
milliseconds on the kernel, so a worker runs a part's worth (0.5 s) of them many times over."""


@pytest.mark.parametrize(
    ("where", "how", "code"),
    [
        ("external", "ctrl-c", 130),
        ("local", "ctrl-c", 130),
        ("local", "sigterm", 143),
        ("local", "sighup", 129),
    ],
)
def test_ctrl_c_keeps_every_finished_row_and_resume_runs_each_point_once(
    tmp_path: Path,
    external: list[str],
    where: str,
    how: str,
    code: int,
    cli: Callable[..., CliResult],
) -> None:
    import psutil

    plan = tmp_path / "slow.toml"
    plan.write_text(SLOW_PLAN)
    out = tmp_path / "sweep"
    cluster = external if where == "external" else ["--workers", "1"]
    process = subprocess.Popen(
        [DAQ, "sweep", str(plan), "--out", str(out), "--flush-every", "0.5", *cluster],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        preexec_fn=default_sigint,
        start_new_session=True,
    )
    try:
        wait_for(
            lambda: bool(SweepStore(out).part_files("trials")) or process.poll() is not None,
            180,
            "the first part file",
        )
        children = psutil.Process(process.pid).children(recursive=True)
        if where == "local":
            assert children  # the local cluster's worker processes
        if how == "ctrl-c":
            # Ctrl-C at a terminal reaches the whole process group: the local workers too.
            os.killpg(process.pid, signal.SIGINT)
        elif how == "sighup":
            # A dropped SSH session: the shell hangs up each of its jobs, a whole group.
            os.killpg(process.pid, signal.SIGHUP)
        else:
            process.send_signal(signal.SIGTERM)  # as `kill PID` does: this process only
        _, err = process.communicate(timeout=120)
    finally:
        if process.poll() is None:
            process.kill()
            process.wait()
    assert process.returncode == code, err
    # Every worker process was stopped with it.
    _, alive = psutil.wait_procs(children, timeout=30)
    assert not alive, alive
    lines = [line for line in err.splitlines() if line.startswith("error: ")]
    assert len(lines) == 1 and "points done and kept in" in lines[0], err
    assert "Traceback" not in err
    kept = load_sweep(out)
    assert 0 < len(kept) < SLOW_POINTS
    assert kept.attrs["sweep"]["runs"][0]["status"] == "interrupted"

    result = cli("sweep", plan, "--out", out, "--resume", *cluster)
    assert result.code == 0, result.err
    assert f"{SLOW_POINTS - len(kept)} points run, {len(kept)} already done" in result.out
    rows = pd.concat(pd.read_parquet(path) for path in SweepStore(out).part_files("trials"))
    assert sorted(rows["point"]) == list(range(SLOW_POINTS))  # every point exactly once
    assert set(load_sweep(out)["outcome"]) == {"success"}


def test_a_dropped_terminal_stops_the_sweep_as_sighup_does(tmp_path: Path) -> None:
    """A dropped SSH session hangs up the sweep's terminal: the kernel sends SIGHUP to the
    session, and the progress bar and the error line have nowhere to go."""
    import contextlib
    import pty
    import select

    import psutil

    plan = tmp_path / "slow.toml"
    plan.write_text(SLOW_PLAN)
    out = tmp_path / "sweep"
    master, slave = pty.openpty()
    terminal = os.ttyname(slave)

    def on_the_terminal() -> None:  # a login session's: the pty is its controlling terminal
        os.setsid()
        descriptor = os.open(terminal, os.O_RDWR)
        for stream in (0, 1, 2):
            os.dup2(descriptor, stream)
        default_sigint()

    process = subprocess.Popen(
        [DAQ, "sweep", str(plan), "--out", str(out), "--flush-every", "0.5", "--workers", "1"],
        preexec_fn=on_the_terminal,
    )
    os.close(slave)

    def first_part() -> bool:
        with contextlib.suppress(OSError):  # read what it draws, as a terminal does
            while select.select([master], [], [], 0)[0]:
                os.read(master, 65536)
        return bool(SweepStore(out).part_files("trials")) or process.poll() is not None

    try:
        wait_for(first_part, 180, "the first part file")
        children = psutil.Process(process.pid).children(recursive=True)
        assert children  # the local cluster's worker processes
    finally:
        os.close(master)  # the session drops
        try:
            code = process.wait(timeout=120)
        finally:
            if process.poll() is None:
                process.kill()
                process.wait()
    assert code == 129
    _, alive = psutil.wait_procs(children, timeout=30)
    assert not alive, alive
    kept = load_sweep(out)
    assert 0 < len(kept) < SLOW_POINTS
    assert kept.attrs["sweep"]["runs"][0]["status"] == "interrupted"


TRIAL_STACK = (
    "daq.trial.spec",
    "daq.core.loop",
    "daq.sim.limb",
    "daq.recording.writer",
    "mcap",
    "pandas",
)


def test_every_worker_is_preloaded_before_its_first_task_even_one_that_joins_later() -> None:
    from distributed import Client, LocalCluster

    from daq.campaign.sweep import PRELOAD_PLUGIN, DaskExecutor, Task, parse_plan

    def loaded() -> dict[str, bool]:
        return {name: name in sys.modules for name in TRIAL_STACK}

    plan = parse_plan(TINY_SWEEP, "tiny", "tiny.toml")
    assert plan.trials is not None
    first = plan.trials[0]
    with (
        LocalCluster(
            n_workers=1, threads_per_worker=1, processes=True, dashboard_address=None
        ) as cluster,
        Client(cluster) as client,
    ):
        before = client.run(loaded)
        assert [set(found.values()) for found in before.values()] == [{False}]  # a fresh one
        DaskExecutor(client).warm(Task(first.point, first.spec, first.plant, None))
        after = client.run(loaded)  # warm() returns once every worker has run it
        assert [set(found.values()) for found in after.values()] == [{True}]
        cluster.scale(2)
        client.wait_for_workers(2, timeout=120)
        # A worker that joins runs the plugin before it takes its first task: a task is
        # what sees the modules here, on each worker.
        for address in client.scheduler_info()["workers"]:
            at_start = client.submit(loaded, workers=[address], pure=False).result(timeout=120)
            assert set(at_start.values()) == {True}, (address, at_start)
        plugins = client.run(lambda dask_worker: sorted(dask_worker.plugins))
        assert len(plugins) == 2
        assert all(PRELOAD_PLUGIN in names for names in plugins.values()), plugins


def test_off_a_terminal_stderr_holds_progress_lines_and_nothing_from_dask(
    tmp_path: Path, plan_file: Path
) -> None:
    out = tmp_path / "sweep"
    result = subprocess.run(
        [DAQ, "sweep", str(plan_file), "--out", str(out), "--workers", "1"],
        capture_output=True,
        text=True,
        timeout=600,
        preexec_fn=default_sigint,
    )
    assert result.returncode == 0, result.stderr
    assert result.stdout.startswith(f"{out}: 12 points run, 0 already done, 0 did not succeed")
    lines = result.stderr.splitlines()
    assert lines and all(line.startswith("sweep: ") for line in lines), result.stderr
    assert lines[-1].startswith("sweep: 12 of 12 done, 0 failed")
    assert "\x1b" not in result.stderr
