"""``qg serve SCENE|STORE [query options] --sam-model DIR --host 127.0.0.1 --port N --token-file FILE --out DIR``:
the scene, its rendered views, SAM embeddings and caches kept in one process, answering over HTTP.

The JSON API and the page are described in qg_dist/serve/app.py; every /api/ request but /api/health
carries ``Authorization: Bearer <token>``, the content of --token-file (created with a random token, mode
0600, when the file does not exist). The server answers /api/health at once (503 with the start-up's
progress until every view is rendered, its label channels made and, with --sam-model, encoded by SAM).
"""

from __future__ import annotations

import argparse
import os
import secrets
from pathlib import Path

from qg_dist.errors import QGInputError

MIN_TOKEN = 16


def add_parser(sub: argparse._SubParsersAction) -> None:
    from qg_dist.cli.query import add_query_args

    p = sub.add_parser("serve", help="keep a scene loaded and answer text queries and clicks over HTTP",
                       description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("scene", help="scene file or tile store")
    add_query_args(p)
    p.add_argument("--host", default="127.0.0.1", help="address to listen on (default 127.0.0.1: this machine only)")
    p.add_argument("--port", type=int, default=8000, help="port (default 8000; 0: any free one)")
    p.add_argument("--token-file", required=True, metavar="FILE",
                   help="file holding the API token (created with a random one if missing)")
    p.add_argument("--previews", action="store_true", help="also write each answer's preview.png into --out")
    p.set_defaults(run=run)


def read_token(path: str) -> str:
    """The token in ``path``; a new random one written there (mode 0600) when the file does not exist."""
    p = Path(path)
    if not p.exists():
        p.parent.mkdir(parents=True, exist_ok=True)
        token = secrets.token_urlsafe(32)
        fd = os.open(p, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
        with os.fdopen(fd, "w") as fh:
            fh.write(token + "\n")
        print(f"wrote a new token to {p}")
        return token
    try:
        token = p.read_text(encoding="utf-8").strip()
    except (OSError, UnicodeDecodeError) as exc:
        raise QGInputError(p, f"cannot read the token: {exc}") from None
    if len(token) < MIN_TOKEN or any(c.isspace() for c in token):
        raise QGInputError(p, f"the token must be at least {MIN_TOKEN} characters with no spaces "
                              "(delete the file to have one made)")
    return token


def run(args) -> int:
    from qg_dist.cli.query import open_session
    from qg_dist.cli.select import load_sam_views
    from qg_dist.serve.app import make_app
    from qg_dist.serve.server import bound_socket, serve_forever
    from qg_dist.serve.service import Service

    if not 0 <= args.port <= 65535:
        raise QGInputError(None, f"--port must be in 0..65535, got {args.port}")
    token = read_token(args.token_file)
    try:
        sock = bound_socket(args.host, args.port)
    except OSError as exc:
        raise QGInputError(None, f"cannot listen on {args.host}:{args.port}: {exc.strerror or exc}") from None
    session = open_session(args, resident=True)
    with session:
        sam = load_sam_views(args, session) if (args.sam_model or os.environ.get("QG_SAM_MODEL")) else None
        if sam is not None:
            sam.sam.cache_size = 0  # SamViews keeps each view's embedding itself
        if session.segmenter is None and sam is None:
            raise QGInputError(None, "nothing to serve: --segmenter none and no --sam-model")
        service = Service(session, sam, args.out, write_previews=args.previews)
        service.start()
        host, port = sock.getsockname()[:2]
        shown = f"[{host}]" if ":" in host else host
        print(f"qg serve: {args.scene} on http://{shown}:{port}/ (page: http://{shown}:{port}/#token=<the token in "
              f"{args.token_file}>); warming up, GET /api/health says when ready", flush=True)
        serve_forever(make_app(service, token), sock, log_level="info", access_log=False)
    return 0
