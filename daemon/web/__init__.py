"""`crackwatch serve`: the web dashboard and its JSON API over the store.

queries.py reads the figures the pages show, svg.py and depthmap.py draw them,
security.py guards the writes (token, session cookie, CSRF), app.py holds the
routes and server.py binds and runs it under uvicorn. Needs the `web` extra
(FastAPI, uvicorn, Jinja2, python-multipart); importing this package alone
needs none of them.
"""
