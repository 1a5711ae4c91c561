"""Names shared by the code and the deployment files in deploy/ (tests/test_deploy.py checks they agree).

    docker build -t ghcr.io/qg-dist/qg-dist:<version> -f deploy/Dockerfile .
"""

from __future__ import annotations

from qg_dist import __version__

RAY_VERSION = "2.61.0"  # the Ray of the image (base image tag, KubeRay rayVersion); clients should match
IMAGE_REPO = "ghcr.io/qg-dist/qg-dist"
IMAGE = f"{IMAGE_REPO}:{__version__}"  # one image for head, CPU and GPU workers and job submitters
APP_DIR = "/home/ray/qg-dist"  # where the image holds the repository (jobs/ entrypoints live under it)
JOB_SCRIPTS = ("jobs/index_scene.py", "jobs/batch_query.py")
TOKEN_SECRET = "qg-dist-ray-token"  # Kubernetes Secret with key auth_token (ray get-auth-token --generate)
STORE_ENV = "QG_STORE"  # the tile store URL (s3://...) on the cluster
