"""deploy/ manifests parse and agree with the code: image name, Ray version, job entrypoints, token auth,
/dev/shm as memory, CPU and GPU worker groups, the store on object storage."""

from __future__ import annotations

import re
import shlex
from pathlib import Path

import pytest

yaml = pytest.importorskip("yaml")
tomllib = pytest.importorskip("tomllib")  # Python >= 3.11

from qg_dist.distributed import deploy  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
DEPLOY = ROOT / "deploy"


def _load(name: str) -> list[dict]:
    return [d for d in yaml.safe_load_all((DEPLOY / name).read_text()) if d is not None]


def _containers(cluster_spec: dict):
    groups = [("head", cluster_spec["headGroupSpec"])] + [(g["groupName"], g) for g in cluster_spec["workerGroupSpecs"]]
    for name, g in groups:
        pod = g["template"]["spec"]
        for c in pod["containers"]:
            yield name, pod, c


def _check_cluster_spec(spec: dict) -> None:
    assert spec["rayVersion"] == deploy.RAY_VERSION
    groups = {g["groupName"]: g for g in spec["workerGroupSpecs"]}
    gpu = [n for n, g in groups.items()
           if any("nvidia.com/gpu" in c["resources"]["limits"] for c in g["template"]["spec"]["containers"])]
    assert gpu and set(groups) - set(gpu), "needs a CPU and a GPU worker group"
    for name, pod, c in _containers(spec):
        assert c["image"] == deploy.IMAGE, (name, c["image"])
        env = {e["name"]: e for e in c["env"]}
        assert env["RAY_AUTH_MODE"]["value"] == "token"
        assert env["RAY_AUTH_TOKEN"]["valueFrom"]["secretKeyRef"]["name"] == deploy.TOKEN_SECRET
        assert env[deploy.STORE_ENV]["value"].startswith("s3://")
        shm = [m["name"] for m in c["volumeMounts"] if m["mountPath"] == "/dev/shm"]
        vols = {v["name"]: v for v in pod["volumes"]}
        assert len(shm) == 1 and vols[shm[0]]["emptyDir"]["medium"] == "Memory"
        assert c["resources"]["requests"]["memory"] == c["resources"]["limits"]["memory"]


def test_raycluster():
    (rc,) = _load("kuberay/raycluster.yaml")
    assert (rc["apiVersion"], rc["kind"]) == ("ray.io/v1", "RayCluster")
    _check_cluster_spec(rc["spec"])


def test_rayjobs_run_existing_job_scripts():
    jobs = _load("kuberay/rayjob.yaml")
    (rc,) = _load("kuberay/raycluster.yaml")
    scripts = set()
    for j in jobs:
        assert (j["apiVersion"], j["kind"]) == ("ray.io/v1", "RayJob")
        spec = j["spec"]
        _check_cluster_spec(spec["rayClusterSpec"])
        assert [g["groupName"] for g in spec["rayClusterSpec"]["workerGroupSpecs"]] == \
               [g["groupName"] for g in rc["spec"]["workerGroupSpecs"]]
        argv = shlex.split(spec["entrypoint"])
        assert argv[0] == "python" and argv[1].startswith(deploy.APP_DIR + "/")
        script = argv[1][len(deploy.APP_DIR) + 1:]
        assert (ROOT / script).is_file(), script
        assert "--out" in argv
        scripts.add(script)
        (sub,) = spec["submitterPodTemplate"]["spec"]["containers"]
        assert sub["image"] == deploy.IMAGE
        assert {e["name"] for e in sub["env"]} >= {"RAY_AUTH_MODE", "RAY_AUTH_TOKEN"}
    assert scripts == set(deploy.JOB_SCRIPTS)


def test_cluster_launcher():
    (c,) = _load("cluster.yaml")
    assert c["docker"]["image"] == deploy.IMAGE
    opts = " ".join(c["docker"]["run_options"])
    assert "RAY_AUTH_MODE=token" in opts and "--shm-size" in opts and f"{deploy.STORE_ENV}=s3://" in opts
    assert all("RAY_AUTH_MODE=token" in cmd for cmd in c["head_start_ray_commands"] + c["worker_start_ray_commands"]
               if "ray start" in cmd)
    types = c["available_node_types"]
    assert c["head_node_type"] in types
    assert any(t["resources"].get("GPU") for t in types.values())
    assert any(not t["resources"].get("GPU") and n != c["head_node_type"] for n, t in types.items())
    assert any(k.endswith("/auth_token") for k in c["file_mounts"])


def test_dockerfile_agrees_with_code():
    text = (DEPLOY / "Dockerfile").read_text()
    base = re.search(r"^ARG RAY_IMAGE=(\S+)", text, re.M).group(1)
    assert base.startswith(f"rayproject/ray:{deploy.RAY_VERSION}-")
    assert f"docker build -t {deploy.IMAGE} -f deploy/Dockerfile ." in text
    assert re.search(r"^WORKDIR (\S+)", text, re.M).group(1) == deploy.APP_DIR
    copied = {m.split()[-2] for m in re.findall(r"^COPY .*$", text, re.M)}
    for src in copied | {s.split("/")[0] for s in deploy.JOB_SCRIPTS}:
        assert (ROOT / src).exists(), src
    extras = set(re.search(r'"\.\[([a-z,]+)\]"', text).group(1).split(","))
    pyproject = tomllib.loads((ROOT / "pyproject.toml").read_text())
    assert extras <= set(pyproject["project"]["optional-dependencies"])
    assert "RAY_AUTH_MODE=token" in text


def test_image_name_is_the_same_everywhere():
    refs = set()
    for f in DEPLOY.rglob("*"):
        if f.is_file():
            refs |= set(re.findall(r"ghcr\.io/[\w./-]+:[\w.-]+", f.read_text()))
    assert refs == {deploy.IMAGE}


def test_index_scene_job_entrypoint(indoor_small, tmp_path, capsys):
    import json
    import runpy

    main = runpy.run_path(str(ROOT / "jobs/index_scene.py"))["main"]
    assert main([str(indoor_small / "scene.ply"), "--out", str(tmp_path / "s.zarr"), "--max-per-tile", "5000"]) == 0
    info = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert info["n_gaussians"] == 20_000 and info["n_tiles"] >= 4
