"""``qg submit --address http://HEAD:8265 [--wait] -- <qg arguments>``: run a qg command as a Ray job.

The job's entrypoint is ``python -m qg_dist.cli.main <qg arguments>`` (or ``python <script> <arguments>``
with ``--script jobs/batch_query.py``), submitted through Ray's JobSubmissionClient with a runtime_env
(``--working-dir`` to ship code, ``--pip`` packages, ``--env KEY=VALUE``). Paths in the qg arguments are
paths on the cluster (a shared filesystem or an s3:// store). With ``--wait`` the job's logs stream here
and the exit status is the job's: 0 succeeded, 1 failed or stopped.

Token authentication: when the cluster runs with RAY_AUTH_MODE=token, set RAY_AUTH_MODE=token here too
and give the token (``ray get-auth-token`` on the head) by ~/.ray/auth_token, RAY_AUTH_TOKEN, or
``--token-file`` (RAY_AUTH_TOKEN_PATH). Without it the cluster refuses the job (exit 2).
"""

from __future__ import annotations

import argparse
import os
import shlex
import sys
import time

from qg_dist.errors import QGInputError

OUT_FLAGS = ("--out", "--results")
TERMINAL = {"SUCCEEDED", "FAILED", "STOPPED"}


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("submit", help="run a qg command (or a jobs/ script) as a job on a Ray cluster",
                       description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--address", default=os.environ.get("RAY_API_SERVER_ADDRESS") or os.environ.get("RAY_ADDRESS"),
                   help="the head's dashboard, http://HEAD:8265 (default: RAY_API_SERVER_ADDRESS / RAY_ADDRESS)")
    p.add_argument("--wait", action="store_true", help="stream the job's logs and exit with its status")
    p.add_argument("--script", metavar="PY", help="run this Python script (e.g. jobs/batch_query.py) instead of qg")
    p.add_argument("--working-dir", metavar="DIR", help="runtime_env working_dir: upload DIR as the job's cwd")
    p.add_argument("--pip", action="append", default=[], metavar="REQ", help="runtime_env pip package; repeatable")
    p.add_argument("--env", action="append", default=[], metavar="KEY=VALUE", help="runtime_env variable; repeatable")
    p.add_argument("--submission-id", metavar="ID", help="job id (default: generated); re-using one is refused")
    p.add_argument("--token-file", metavar="PATH", help="Ray auth token file (sets RAY_AUTH_TOKEN_PATH)")
    p.add_argument("--entrypoint-cpus", type=float, default=None, metavar="N", help="CPUs reserved for the driver")
    p.add_argument("--timeout", type=float, default=0, metavar="S", help="with --wait: give up after S seconds (0: never)")
    p.add_argument("qg_args", nargs=argparse.REMAINDER, metavar="-- ARGS", help="the qg command line to run")
    p.set_defaults(run=run)


def entrypoint(args: argparse.Namespace) -> str:
    rest = list(args.qg_args)
    if rest and rest[0] == "--":
        rest = rest[1:]
    if not rest:
        raise QGInputError(None, "nothing to run: give the qg arguments after --, e.g. qg submit -- batch S --queries Q --out O")
    if args.script:
        return shlex.join(["python", args.script, *rest])
    return shlex.join(["python", "-m", "qg_dist.cli.main", *rest])


def results_location(rest: list[str]) -> str | None:
    """The output folder named by the job's arguments (``--out X`` / ``--out=X``), if any."""
    for i, a in enumerate(rest):
        for flag in OUT_FLAGS:
            if a == flag and i + 1 < len(rest):
                return rest[i + 1]
            if a.startswith(flag + "="):
                return a.split("=", 1)[1]
    return None


def runtime_env(args: argparse.Namespace) -> dict:
    env = {}
    for item in args.env:
        k, sep, v = item.partition("=")
        if not sep or not k:
            raise QGInputError(None, f"--env expects KEY=VALUE, got {item!r}")
        env[k] = v
    rt: dict = {"env_vars": env} if env else {}
    if args.working_dir:
        if not os.path.isdir(args.working_dir):
            raise QGInputError(args.working_dir, "--working-dir is not a folder")
        rt["working_dir"] = args.working_dir
        rt["excludes"] = [".venv", ".git", "out", "storage", "*.zarr", "__pycache__"]
    if args.pip:
        rt["pip"] = list(args.pip)
    return rt


def _client(address: str):
    try:
        from ray.job_submission import JobSubmissionClient
    except ImportError:
        raise QGInputError(None, "qg submit needs Ray: pip install 'qg-dist[ray]'") from None
    try:
        return JobSubmissionClient(address)
    except Exception as exc:  # connection refused, authentication error, bad address
        raise QGInputError(address, _one_line(exc)) from None


def _one_line(exc: Exception) -> str:
    text = f"{type(exc).__name__}: {exc}".strip()
    first = text.splitlines()[0] if text else type(exc).__name__
    if "authentication" in text.lower() or "401" in text or "403" in text:
        return f"refused by the cluster: authentication failed ({first[:200]}); give the token (see qg submit --help)"
    return first[:300]


def run(args: argparse.Namespace) -> int:
    if not args.address:
        raise QGInputError(None, "--address is required (http://HEAD:8265), or set RAY_ADDRESS")
    if args.token_file:
        if not os.path.isfile(args.token_file):
            raise QGInputError(args.token_file, "no such token file")
        os.environ["RAY_AUTH_TOKEN_PATH"] = os.path.abspath(args.token_file)
        os.environ.setdefault("RAY_AUTH_MODE", "token")
    cmd = entrypoint(args)
    rt = runtime_env(args)
    client = _client(args.address)
    kw = {} if args.entrypoint_cpus is None else {"entrypoint_num_cpus": args.entrypoint_cpus}
    try:
        job_id = client.submit_job(entrypoint=cmd, runtime_env=rt or None, submission_id=args.submission_id,
                                   metadata={"tool": "qg-dist"}, **kw)
    except Exception as exc:
        raise QGInputError(args.address, _one_line(exc)) from None
    rest = [a for a in args.qg_args if a != "--"]
    where = results_location(rest)
    print(f"submitted {job_id}: {cmd}")
    if where:
        print(f"results: {where} (on the cluster's filesystem)")
    if not args.wait:
        print(f"follow: ray job logs --address {args.address} -f {job_id}")
        return 0
    status = _stream(client, job_id, args.timeout)
    print(f"job {job_id}: {status}" + (f"; results in {where}" if where and status == "SUCCEEDED" else ""))
    return 0 if status == "SUCCEEDED" else 1


def _stream(client, job_id: str, timeout: float) -> str:
    import asyncio

    async def tail():
        async for lines in client.tail_job_logs(job_id):
            sys.stdout.write(lines)
            sys.stdout.flush()

    try:
        asyncio.run(asyncio.wait_for(tail(), timeout or None))
    except asyncio.TimeoutError:
        print(f"qg submit: gave up waiting after {timeout:g} s (the job keeps running)", file=sys.stderr)
    except Exception as exc:  # the log stream broke: fall back to polling the status
        print(f"qg submit: log stream ended ({_one_line(exc)}); polling the status", file=sys.stderr)
    t0 = time.monotonic()
    while True:
        status = str(client.get_job_status(job_id)).split(".")[-1]
        if status in TERMINAL or (timeout and time.monotonic() - t0 > timeout):
            return status
        time.sleep(0.5)


def main(argv: list[str] | None = None) -> int:
    """``python -m qg_dist.cli.submit ...`` (the same as ``qg submit ...``)."""
    parser = argparse.ArgumentParser(prog="qg")
    add_parser(parser.add_subparsers(dest="command", required=True))
    args = parser.parse_args(["submit", *(sys.argv[1:] if argv is None else argv)])
    try:
        return int(args.run(args) or 0)
    except QGInputError as exc:
        print(f"qg submit: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
