"""Execution backends: local in-process, local process pool and a real Ray cluster give the same
comparison; dead workers are retried, a killed driver's rerun skips finished units; bad input.

The Ray cluster is started by the tests on the loopback address (``ray start --head --block``
in a process group of its own, stopped by signalling that group: no machine-wide ``ray stop``)
with a token of its own (Ray's default token authentication).
"""

from __future__ import annotations

import io
import json
import os
import secrets
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
import zipfile
from pathlib import Path

import pytest
import torch

from rqcli.backends import Event, GridStatus, LocalBackend, get_backend
from rqcli.backends.files import collect_files, install_files, relocate, relocate_record
from rqcli.comparison import compare
from rqcli.errors import RQError

try:
    import ray
except ImportError:  # the extra is not installed: only the tests that need no Ray run
    ray = None
needs_ray = pytest.mark.skipif(ray is None, reason="Ray is not installed (pip install rqcli[ray])")

HP = {"learning_starts": 50, "train_freq": 16, "gradient_steps": 4}
METHODS = ("prior", "residual", "greedy")
SEEDS = (0, 1)
UNITS = ("prior", "residual_0", "residual_1", "greedy_0", "greedy_1")
TRAINED = [u for u in UNITS if u != "prior"]
RAY_PORT = 26391  # fixed; the next free one above it if taken

# -|x|/2.4 like rewards/cartpole_center.yaml; marks each process that calls it (pids/<pid>)
# and, while a file named "slow" sits beside it, sleeps 10 ms in each of the first 300 calls a
# process makes after its mark appears (so that units can be killed mid-run)
ADDON_CODE = """
import os, time
from pathlib import Path

HERE = Path(__file__).resolve().parent
TASK = "cartpole"
calls = 0


def addon_reward(obs, action, next_obs, info):
    global calls
    mark = HERE / "pids" / str(os.getpid())
    if not mark.exists():
        mark.write_text("")
        calls = 0
    calls += 1
    if calls <= 300 and (HERE / "slow").exists():
        time.sleep(0.01)
    return -abs(float(next_obs[0])) / 2.4
"""


# ---- fixtures ------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def addon(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("addon")
    (root / "pids").mkdir()
    path = root / "center_marked.py"
    path.write_text(ADDON_CODE)
    return path


@pytest.fixture(scope="module")
def prior_zip(tmp_path_factory) -> Path:
    from rqcli.training import train_prior

    out = tmp_path_factory.mktemp("prior") / "soft_dqn"
    kw = dict(timesteps=300, out=out, eval_episodes=0, progress=False)
    return train_prior("cartpole", "soft-dqn", hp={"learning_starts": 50}, **kw).model_path


def _compare(prior, addon, out, **kw):
    args = dict(methods=METHODS, timesteps=300, seeds=SEEDS, episodes=5, out=out, hp=HP)
    return compare("cartpole", prior, addon, plots=False, **{**args, **kw})


@pytest.fixture(scope="module")
def reference(prior_zip, addon, tmp_path_factory):
    """The comparison on the default backend: in this process, one unit after another."""
    out = tmp_path_factory.mktemp("local") / "cmp"
    start = time.perf_counter()
    result = _compare(prior_zip, addon, out)
    return out, result, time.perf_counter() - start


def _free_port(start: int) -> int:
    for port in range(start, start + 100):
        with socket.socket() as s:
            try:
                s.bind(("127.0.0.1", port))
            except OSError:
                continue
            return port
    raise RuntimeError("no free port")


@pytest.fixture(scope="module")
def ray_cluster():
    """A one-node Ray cluster on 127.0.0.1 (2 CPUs); this process connected to it."""
    saved = {k: os.environ.get(k) for k in ("RAY_AUTH_TOKEN", "RAY_USAGE_STATS_ENABLED")}
    os.environ["RAY_AUTH_TOKEN"] = secrets.token_hex(16)
    os.environ["RAY_USAGE_STATS_ENABLED"] = "0"
    port = _free_port(RAY_PORT)
    temp = tempfile.mkdtemp(prefix="rqray-", dir="/tmp")  # short: Ray's socket paths
    ray_bin = Path(sys.executable).with_name("ray")
    cmd = [
        str(ray_bin), "start", "--head", "--block", "--node-ip-address", "127.0.0.1",
        "--port", str(port), "--num-cpus", "2", "--include-dashboard", "false",
        "--disable-usage-stats", "--temp-dir", temp,
    ]  # fmt: skip
    log = open(Path(temp) / "ray-start.log", "w")
    proc = subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT, start_new_session=True)
    address = f"127.0.0.1:{port}"
    try:
        deadline = time.time() + 90
        while True:
            assert proc.poll() is None, (Path(temp) / "ray-start.log").read_text()[-2000:]
            try:
                socket.create_connection(("127.0.0.1", port), timeout=1).close()
                break
            except OSError:
                assert time.time() < deadline, "ray start did not come up"
                time.sleep(0.5)
        ray.init(address=address, log_to_driver=False, logging_level="ERROR")
        yield address
    finally:
        if ray.is_initialized():
            ray.shutdown()
        proc.send_signal(signal.SIGTERM)  # --block: stops the processes it started
        try:
            proc.wait(30)
        except subprocess.TimeoutExpired:
            pass
        try:
            os.killpg(proc.pid, signal.SIGKILL)  # anything left in our own process group
        except ProcessLookupError:
            pass
        proc.wait(10)
        log.close()
        shutil.rmtree(temp, ignore_errors=True)
        for key, value in saved.items():
            if value is None:
                os.environ.pop(key, None)
            else:
                os.environ[key] = value


@pytest.fixture(scope="module")
def on_ray(prior_zip, addon, ray_cluster, tmp_path_factory):
    out = tmp_path_factory.mktemp("ray") / "cmp"
    start = time.perf_counter()
    result = _compare(prior_zip, addon, out, backend="ray")
    return out, result, time.perf_counter() - start


# ---- helpers -------------------------------------------------------------------------------
def _eval(out: Path, unit: str) -> dict:
    return json.loads((out / "runs" / unit / "eval.json").read_text())


def _weights(zip_path: Path) -> dict[str, torch.Tensor]:
    with zipfile.ZipFile(zip_path) as z:
        return torch.load(io.BytesIO(z.read("policy.pth")), weights_only=True)


def _layout(run_dir: Path) -> set[str]:
    """The run directory's files (TensorBoard event files by directory: their names hold
    host, pid and time)."""
    names = set()
    for rel in collect_files(run_dir):
        names.add(rel.rsplit("/", 1)[0] + "/<events>" if "tfevents" in rel else rel)
    return names


def assert_same_results(a: Path, b: Path) -> None:
    """Every unit: the same evaluation numbers, episode by episode; trained units: the same
    model weights and the same run directory layout."""
    for unit in UNITS:
        ea, eb = _eval(a, unit), _eval(b, unit)
        assert ea["summary"] == eb["summary"], unit
        assert ea["episodes"] == eb["episodes"], unit
        assert ea["train_fingerprint"] == eb["train_fingerprint"], unit
        assert ea["eval_fingerprint"] == eb["eval_fingerprint"], unit
    for unit in TRAINED:
        wa, wb = (
            _weights(a / "runs" / unit / "model.zip"),
            _weights(b / "runs" / unit / "model.zip"),
        )
        assert wa.keys() == wb.keys()
        assert all(torch.equal(wa[k], wb[k]) for k in wa), unit
        assert _layout(a / "runs" / unit) == _layout(b / "runs" / unit), unit
    ra = json.loads((a / "results.json").read_text())["results"]
    rb = json.loads((b / "results.json").read_text())["results"]
    assert {m: ra[m]["aggregate"] for m in ra} == {m: rb[m]["aggregate"] for m in rb}


def _status(out: Path) -> dict:
    return json.loads((out / "status.json").read_text())


def _kill_first_worker(pids: Path, found: list, stop: threading.Event) -> None:
    """SIGKILL the first process other than this one that calls the add-on."""
    while not stop.is_set():
        for mark in pids.iterdir():
            pid = int(mark.name)
            if pid != os.getpid():
                try:
                    os.kill(pid, signal.SIGKILL)
                except ProcessLookupError:
                    continue
                found.append(pid)
                return
        time.sleep(0.02)


def _slow(addon: Path, on: bool) -> None:
    marker = addon.parent / "slow"
    marker.touch() if on else marker.unlink(missing_ok=True)
    for mark in (addon.parent / "pids").iterdir():
        mark.unlink()


# ---- the same results everywhere -----------------------------------------------------------
@pytest.mark.slow
@needs_ray
def test_ray_gives_the_local_results(reference, on_ray):
    out, result, _ = on_ray
    assert_same_results(reference[0], out)
    status = _status(out)
    assert status["outcome"] == "finished" and status["backend"]["name"] == "ray"
    assert status["counts"]["done"] == len(UNITS)
    assert all(u["state"] == "done" and u["node"] and u["pid"] for u in status["units"].values())
    # results come back as bytes: no path of the worker's scratch directory is left anywhere
    for rel, data in collect_files(out / "runs").items():
        if rel.endswith((".json", ".yaml", ".txt", ".csv")):
            assert b"rq-units" not in data, rel
    assert _eval(out, "residual_0")["run_dir"] == str(out / "runs" / "residual_0")


@needs_ray
def test_ray_evaluates_a_trained_run_it_is_sent(reference, prior_zip, addon, on_ray, tmp_path):
    """A run dir with model.zip but no eval.json goes to the worker as bytes and is only
    evaluated; trained with other settings, the worker's RQError comes back as it is."""
    out = tmp_path / "cmp"
    shutil.copytree(on_ray[0], out)
    run = out / "runs" / "residual_0"
    (run / "eval.json").unlink()
    model = (run / "model.zip").read_bytes()
    one = dict(methods=("residual",), seeds=(0,), backend="ray")
    _compare(prior_zip, addon, out, **one)
    assert (run / "model.zip").read_bytes() == model  # not retrained
    assert _eval(out, "residual_0")["episodes"] == _eval(reference[0], "residual_0")["episodes"]
    (run / "eval.json").unlink()
    with pytest.raises(RQError, match="trained with other settings.*timesteps"):
        _compare(prior_zip, addon, out, timesteps=301, **one)
    assert (run / "model.zip").read_bytes() == model
    assert _status(out)["units"]["residual_0"]["state"] == "failed"


@pytest.mark.slow
def test_local_pool_gives_the_same_results_and_retries_a_killed_worker(
    reference, prior_zip, addon, tmp_path
):
    out = tmp_path / "cmp"
    _slow(addon, True)
    killed: list[int] = []
    stop = threading.Event()
    killer = threading.Thread(target=_kill_first_worker, args=(addon.parent / "pids", killed, stop))
    killer.start()
    try:
        _compare(prior_zip, addon, out, workers=2)
    finally:
        stop.set()
        killer.join()
        _slow(addon, False)
    assert killed, "no pool worker was seen running a unit"
    assert_same_results(reference[0], out)
    status = _status(out)
    assert status["backend"]["workers"] == 2 and status["outcome"] == "finished"
    assert sum(u["retries"] for u in status["units"].values()) >= 1


@pytest.mark.slow
@needs_ray
def test_ray_retries_a_unit_whose_worker_is_killed(reference, prior_zip, addon, on_ray, tmp_path):
    out = tmp_path / "cmp"
    _slow(addon, True)
    killed: list[int] = []
    stop = threading.Event()
    killer = threading.Thread(target=_kill_first_worker, args=(addon.parent / "pids", killed, stop))
    killer.start()
    try:
        _compare(prior_zip, addon, out, backend="ray")
    finally:
        stop.set()
        killer.join()
        _slow(addon, False)
    assert killed, "no Ray worker was seen running a unit"
    assert_same_results(reference[0], out)
    units = _status(out)["units"].values()
    retried = [u for u in units if u["retries"]]
    assert retried and all(u["attempt"] >= 2 and u["state"] == "done" for u in retried)


@pytest.mark.slow
@needs_ray
def test_interrupted_ray_driver_rerun_skips_finished_units(
    reference, prior_zip, addon, on_ray, tmp_path
):
    """Ctrl-C in the driver (here: from its progress callback) after the first unit is done."""
    out = tmp_path / "cmp"

    def interrupt(done, total, what):
        if done >= 1:
            raise KeyboardInterrupt

    _slow(addon, True)
    try:
        with pytest.raises(KeyboardInterrupt):
            _compare(prior_zip, addon, out, backend="ray", progress=interrupt)
    finally:
        _slow(addon, False)
    status = _status(out)
    assert status["outcome"] == "interrupted"
    assert not any(u["state"] == "running" for u in status["units"].values())
    _assert_rerun_skips_finished(reference, prior_zip, addon, out, backend="ray")


@pytest.mark.slow
def test_killed_driver_rerun_skips_finished_units(reference, prior_zip, addon, tmp_path):
    """``rq compare`` killed with SIGKILL after its first unit, then run again."""
    out = tmp_path / "cmp"
    hp = [a for k, v in HP.items() for a in ("--hp", f"{k}={v}")]
    cmd = [
        sys.executable, "-m", "rqcli", "compare", "--task", "cartpole", "--prior", str(prior_zip),
        "--addon", str(addon), "--methods", ",".join(METHODS), "--seeds", "0,1",
        "--timesteps", "300", "--episodes", "5", *hp, "--out", str(out), "--json",
    ]  # fmt: skip
    driver = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    try:
        deadline = time.time() + 120
        while not list((out / "runs").glob("*/eval.json")):
            assert driver.poll() is None, driver.stderr.read().decode()[-2000:]
            assert time.time() < deadline, "no unit finished"
            time.sleep(0.05)
        driver.kill()  # no cleanup at all
        driver.wait(30)
    finally:
        if driver.poll() is None:
            driver.kill()
        driver.stderr.close()
    _assert_rerun_skips_finished(reference, prior_zip, addon, out)


def _assert_rerun_skips_finished(reference, prior_zip, addon, out: Path, **kw) -> None:
    finished = {p.parent.name: p.stat().st_mtime_ns for p in (out / "runs").glob("*/eval.json")}
    assert 1 <= len(finished) < len(UNITS)
    _compare(prior_zip, addon, out, **kw)
    again = {p.parent.name: p.stat().st_mtime_ns for p in (out / "runs").glob("*/eval.json")}
    assert {u: again[u] for u in finished} == finished  # not redone
    assert set(again) == set(UNITS)
    status = _status(out)
    assert status["outcome"] == "finished" and status["counts"]["earlier"] == len(finished)
    assert {k for k, u in status["units"].items() if u["earlier"]} == set(finished)
    assert_same_results(reference[0], out)


# ---- bad input -----------------------------------------------------------------------------
def _cli(args: list[str], capsys) -> tuple[int, str]:
    from rqcli.cli import main

    old = sys.argv
    sys.argv = ["rq", *args]
    try:
        with pytest.raises(SystemExit) as exc:
            main()
    finally:
        sys.argv = old
    return exc.value.code, capsys.readouterr().err.strip()


def _compare_args(prior, addon, out) -> list[str]:
    return ["compare", "--task", "cartpole", "--prior", str(prior), "--addon", str(addon),
            "--methods", "prior", "--episodes", "1", "--out", str(out)]  # fmt: skip


def test_ray_backend_without_ray_installed(prior_zip, addon, tmp_path, monkeypatch, capsys):
    monkeypatch.setitem(sys.modules, "ray", None)  # `import ray` raises ImportError
    code, err = _cli([*_compare_args(prior_zip, addon, tmp_path / "x"), "--backend", "ray"], capsys)
    assert code == 2 and len(err.splitlines()) == 1 and "pip install rqcli[ray]" in err
    assert not (tmp_path / "x").exists()


@needs_ray
def test_unreachable_address_fails_fast(prior_zip, addon, tmp_path, capsys):
    port = _free_port(RAY_PORT + 200)  # nothing listens there
    args = _compare_args(prior_zip, addon, tmp_path / "x")
    start = time.perf_counter()
    code, err = _cli([*args, "--backend", "ray", "--address", f"127.0.0.1:{port}"], capsys)
    assert time.perf_counter() - start < 30
    assert code == 2 and len(err.splitlines()) == 1 and f"127.0.0.1:{port}" in err
    for bad, what in (
        (["--backend", "ray", "--address", "nowhere"], "HOST:PORT"),
        (["--backend", "local", "--address", "127.0.0.1:1"], "--backend ray"),
        (["--workers", "0"], "--workers"),
        (["--backend", "slurm"], "unknown backend"),
    ):
        code, err = _cli([*args, *bad], capsys)
        assert code == 2 and len(err.splitlines()) == 1 and what in err, (bad, err)


# ---- the pieces ----------------------------------------------------------------------------
def test_install_files_swaps_the_whole_directory(tmp_path):
    run = tmp_path / "runs" / "residual_0"
    run.mkdir(parents=True)
    (run / "stale.txt").write_text("from an interrupted run")
    files = {"eval.json": b'{"run_dir": "/scratch/x"}', "tb/a/events": b"\x00\x01"}
    install_files(run, relocate(files, {"/scratch/x": str(run)}))
    assert sorted(p.relative_to(run).as_posix() for p in run.rglob("*") if p.is_file()) == [
        "eval.json",
        "tb/a/events",
    ]
    assert json.loads((run / "eval.json").read_text()) == {"run_dir": str(run)}
    assert [p.name for p in run.parent.iterdir()] == ["residual_0"]  # no temp dirs left
    assert relocate_record({"a": ["/scratch/x/m.zip"]}, {"/scratch/x": "r"}) == {"a": ["r/m.zip"]}
    assert collect_files(run, skip=("tb",)) == {"eval.json": (run / "eval.json").read_bytes()}


def test_grid_status_file(tmp_path):
    path = tmp_path / "status.json"
    status = GridStatus(path, {"name": "x"}, [("a", "A"), ("b", "B")], [("c", "C")])
    status(Event("a", "running", node="n1", pid=7))
    status(Event("a", "note", note="training"))
    status(Event("a", "retrying", error="worker died"))
    status(Event("a", "running", node="n2", pid=8, attempt=2))
    status(Event("a", "done"))
    data = json.loads(path.read_text())
    a = data["units"]["a"]
    assert (a["state"], a["node"], a["attempt"], a["retries"], a["note"]) == (
        "done", "n2", 2, 1, "training",
    )  # fmt: skip
    assert data["counts"] == {
        "queued": 1, "running": 0, "retrying": 0, "done": 1, "failed": 0, "earlier": 1,
    }  # fmt: skip
    status.finish("interrupted")
    assert json.loads(path.read_text())["outcome"] == "interrupted"
    assert isinstance(get_backend("local"), LocalBackend)
    with pytest.raises(RQError, match="Backend object"):
        get_backend(LocalBackend(), workers=2)
