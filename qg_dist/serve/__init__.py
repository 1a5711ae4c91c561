"""qg serve: a scene kept loaded behind a small JSON API and a web page.

    service.py  the resident session, SAM on its views, answers, downloads; one lock around compute
    app.py      the Starlette app: routes, token check, request validation, errors as {"error": ...}
    page.html   the page (plain HTML and JS, served as is)
    server.py   uvicorn on a socket, in the foreground (qg serve) or a thread (tests, benchmarks)
"""
