"""`qg submit` against a real Ray head on loopback with token authentication (no mocks).

The cluster is started with ``ray start --head --block`` in its own process group and stopped by signalling
that group (and any leftover process of its temp dir, by pid): ``ray stop`` would stop every Ray cluster of
this user on the machine, other people's included.
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
import urllib.error
import urllib.request
from pathlib import Path

import pytest

pytest.importorskip("ray")
pq = pytest.importorskip("pyarrow.parquet")

from qg_dist.cli import submit  # noqa: E402

BIN = Path(sys.executable).parent


def _free_ports(n: int) -> list[int]:
    socks = [socket.socket() for _ in range(n)]
    for s in socks:
        s.bind(("127.0.0.1", 0))
    ports = [s.getsockname()[1] for s in socks]
    for s in socks:
        s.close()
    return ports


def test_entrypoint_and_results_location():
    p = __import__("argparse").ArgumentParser()
    submit.add_parser(p.add_subparsers())
    a = p.parse_args(["submit", "--address", "http://h:8265", "--", "batch", "s.ply", "--queries", "q", "--out", "o b"])
    assert submit.entrypoint(a) == "python -m qg_dist.cli.main batch s.ply --queries q --out 'o b'"
    assert submit.results_location(["batch", "--out=x"]) == "x"
    a = p.parse_args(["submit", "--script", "jobs/batch_query.py", "--env", "A=1", "--", "s", "--out", "o"])
    assert submit.entrypoint(a).startswith("python jobs/batch_query.py s")
    assert submit.runtime_env(a) == {"env_vars": {"A": "1"}}
    assert submit.main(["--address", "http://h:1"]) == 2  # nothing to run: one-line error, exit 2


def _kill_cluster(head: subprocess.Popen, temp_dir: str) -> None:
    try:
        os.killpg(head.pid, signal.SIGTERM)
    except ProcessLookupError:
        pass
    try:
        head.wait(5)
    except subprocess.TimeoutExpired:
        os.killpg(head.pid, signal.SIGKILL)
        head.wait(5)
    for pid in os.listdir("/proc"):  # leftovers of *this* cluster only (they name its temp dir)
        if not pid.isdigit():
            continue
        try:
            cmd = Path(f"/proc/{pid}/cmdline").read_bytes()
        except OSError:
            continue
        if temp_dir.encode() in cmd and int(pid) != os.getpid():
            try:
                os.kill(int(pid), signal.SIGKILL)
            except ProcessLookupError:
                pass


@pytest.fixture(scope="module")
def token_head():
    """(address, env with the token, env without it) of a token-auth head on 127.0.0.1."""
    temp_dir = tempfile.mkdtemp(prefix="qgray", dir="/tmp")
    home = Path(temp_dir) / "home"
    home.mkdir()
    env = dict(os.environ, HOME=str(home), RAY_AUTH_MODE="token", PATH=f"{BIN}:{os.environ['PATH']}",
               RAY_USAGE_STATS_ENABLED="0")
    for k in ("RAY_AUTH_TOKEN", "RAY_AUTH_TOKEN_PATH", "RAY_ADDRESS", "RAY_API_SERVER_ADDRESS"):
        env.pop(k, None)
    # token auth: the head refuses to start until a token exists
    token = subprocess.run([str(BIN / "ray"), "get-auth-token", "--generate"], env=env, capture_output=True,
                           text=True, check=True).stdout.strip().splitlines()[-1]
    assert (home / ".ray" / "auth_token").is_file() and len(token) >= 16
    gcs, dash, client, agent, agent_grpc, rt_agent, metrics, nm, om = _free_ports(9)
    head = subprocess.Popen(
        [str(BIN / "ray"), "start", "--head", "--block", "--node-ip-address", "127.0.0.1", "--port", str(gcs),
         "--dashboard-host", "127.0.0.1", "--dashboard-port", str(dash), "--include-dashboard", "true",
         "--ray-client-server-port", str(client), "--dashboard-agent-listen-port", str(agent),
         "--dashboard-agent-grpc-port", str(agent_grpc), "--runtime-env-agent-port", str(rt_agent),
         "--metrics-export-port", str(metrics), "--node-manager-port", str(nm), "--object-manager-port", str(om),
         "--num-cpus", "2", "--temp-dir", temp_dir, "--disable-usage-stats"],
        env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, start_new_session=True)
    address = f"http://127.0.0.1:{dash}"
    try:
        deadline = time.monotonic() + 60
        while True:  # up when the jobs API answers (401 without a token is an answer)
            try:
                urllib.request.urlopen(f"{address}/api/version", timeout=2)
                break
            except urllib.error.HTTPError:
                break
            except OSError:
                if head.poll() is not None or time.monotonic() > deadline:
                    pytest.fail(f"ray start --head failed: {head.stderr.read().decode()[-2000:]}")
                time.sleep(0.5)
        no_token = dict(env, HOME=str(Path(temp_dir) / "nobody"))
        yield address, env, no_token, token
    finally:
        _kill_cluster(head, temp_dir)
        shutil.rmtree(temp_dir, ignore_errors=True)


def _qg_submit(args: list[str], env: dict, timeout: float = 120) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "qg_dist.cli.submit", *args], env=env, capture_output=True,
                          text=True, timeout=timeout)


@pytest.mark.slow
def test_submit_batch_query_job_with_token(token_head, indoor_small, tmp_path):
    address, env, no_token, token = token_head
    queries = tmp_path / "queries.txt"
    queries.write_text("pink teddy bear\nnavy vase\n")
    out = tmp_path / "res"
    r = _qg_submit(["--address", address, "--wait", "--script", str(Path(__file__).parents[1] / "jobs/batch_query.py"),
                    "--", str(indoor_small / "scene.ply"), "--queries", str(queries), "--out", str(out),
                    "--views", "4"], env)
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    assert f"results: {out}" in r.stdout and "SUCCEEDED" in r.stdout
    t = pq.read_table(out / "instances.parquet").to_pylist()
    assert {row["query"] for row in t} == {"pink teddy bear", "navy vase"}
    last = json.loads([ln for ln in r.stdout.splitlines() if ln.startswith('{"results"')][-1])
    assert last["rows"] == len(t)

    # a failing job: exit status 1, and its error is in the streamed log
    r = _qg_submit(["--address", address, "--wait", "--", "batch", str(indoor_small / "scene.ply"),
                    "--queries", str(tmp_path / "missing.txt"), "--out", str(tmp_path / "o2")], env)
    assert r.returncode == 1 and "FAILED" in r.stdout and "missing.txt" in r.stdout


@pytest.mark.slow
def test_no_token_no_job(token_head, tmp_path):
    address, env, no_token, token = token_head
    # the server refuses a request without the token (401) and with a wrong one (403)
    with pytest.raises(urllib.error.HTTPError) as e:
        urllib.request.urlopen(f"{address}/api/jobs/", timeout=5)
    assert e.value.code == 401
    req = urllib.request.Request(f"{address}/api/jobs/", headers={"Authorization": "Bearer not-the-token"})
    with pytest.raises(urllib.error.HTTPError) as e:
        urllib.request.urlopen(req, timeout=5)
    assert e.value.code == 403
    req = urllib.request.Request(f"{address}/api/jobs/", headers={"Authorization": f"Bearer {token}"})
    assert urllib.request.urlopen(req, timeout=5).status == 200
    # qg submit without the token: one-line error, exit 2, no job
    for bad_env in (no_token, dict(env, RAY_AUTH_TOKEN="wrong-token")):
        r = _qg_submit(["--address", address, "--", "batch", "s.ply", "--queries", "q", "--out", "o"], bad_env, 60)
        assert r.returncode == 2, r.stdout + r.stderr
        assert "authentication" in r.stderr.lower() and len(r.stderr.strip().splitlines()) == 1
    # the token by file works too
    tok = tmp_path / "tok"
    tok.write_text(token)
    r = _qg_submit(["--address", address, "--token-file", str(tok), "--", "--version"], no_token, 60)
    assert r.returncode == 0 and "submitted" in r.stdout, r.stderr
