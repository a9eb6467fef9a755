"""The dashboard's API, pages, guards and command line, through FastAPI's test client.

The store is a real one (webstore.py: daily simulated scans through the daemon's cycle).
The browser's view of the same pages is test_web_browser.py.
"""

from __future__ import annotations

import datetime as dt
import json
import re
import socket
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("fastapi", reason="the web extra is not installed")
pytest.importorskip("httpx", reason="httpx (webtest extra) is not installed")

from fastapi.testclient import TestClient
from webstore import DAYS, TARGET

from crackwatch.daemon.cli import main
from crackwatch.daemon.store import KeptScan, open_store, upgrade
from crackwatch.daemon.web.app import AppSettings, create_app
from crackwatch.daemon.web.security import Guard, check_bind, is_loopback, read_token
from crackwatch.drivers.errors import InputError

TOKEN = "a-long-enough-test-token-0123456789"


def _client(state: Path, token: str | None = None, **kw: object) -> Iterator[TestClient]:
    store = open_store(state)
    settings = AppSettings(
        store=store,
        state_dir=state,
        token=token,
        allowed_hosts=("testserver", "127.0.0.1"),
        **kw,  # type: ignore[arg-type]
    )
    with TestClient(create_app(settings)) as client:
        yield client
    store.close()


@pytest.fixture
def client(state: Path) -> Iterator[TestClient]:
    yield from _client(state)


@pytest.fixture
def token_client(state: Path) -> Iterator[TestClient]:
    yield from _client(state, TOKEN)


def test_targets_and_breaks(client: TestClient) -> None:
    targets = client.get("/api/targets").json()
    assert [t["name"] for t in targets] == [TARGET]
    assert targets[0]["scans"] == DAYS and targets[0]["open_alerts"] == 1
    breaks = client.get(f"/api/targets/{TARGET}/breaks").json()
    assert [b["break"] for b in breaks] == ["B1", "B2"]
    b1 = breaks[0]
    assert b1["measurements"] == DAYS
    # B1 widens 1 mm a day in the simulator; the interval holds it, B2's holds 0.
    lo, hi = b1["rate_ci95_mm_per_day"]
    assert lo < 1.0 < hi and lo > 0
    lo2, hi2 = breaks[1]["rate_ci95_mm_per_day"]
    assert lo2 < 0 < hi2


def test_latest_figures_match_the_history(client: TestClient) -> None:
    breaks = client.get(f"/api/targets/{TARGET}/breaks").json()
    for b in breaks:
        rows = client.get(f"/api/targets/{TARGET}/breaks/{b['break']}/history").json()
        assert b["width_mm"] == rows[-1]["width_mm"]
        assert b["width_sigma_mm"] == rows[-1]["width_sigma_mm"]
        assert b["last_scan"] == rows[-1]["scan"]


def test_history_is_the_cli_json(
    client: TestClient, state: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    api = client.get(f"/api/targets/{TARGET}/breaks/B1/history").json()
    assert main(["history", "--state-dir", str(state), "--break", "B1", "--format", "json"]) == 0
    assert api == json.loads(capsys.readouterr().out)
    since = api[2]["time"]
    later = client.get(f"/api/targets/{TARGET}/breaks/B1/history", params={"since": since})
    assert later.json() == api[2:]


def test_the_index_has_a_row_a_target_and_the_target_page_its_breaks(
    client: TestClient,
) -> None:
    """The index names each target's widest and fastest-widening break (from the same
    summaries as the API); the target's page lists every break, newest scans linked."""
    breaks = {b["break"]: b for b in client.get(f"/api/targets/{TARGET}/breaks").json()}
    widest = max(breaks.values(), key=lambda b: b["width_mm"])
    fastest = max(breaks.values(), key=lambda b: b["rate_mm_per_day"])
    index = client.get("/").text
    (row,) = re.findall(r'<tr data-target="[^"]*">.*?</tr>', index, re.S)
    cells = re.findall(r"<td[^>]*>(.*?)</td>", row, re.S)
    assert (
        re.sub("<[^>]+>", "", cells[8])
        .strip()
        .startswith(f"{widest['break']} {widest['width_mm']:.3f} ± ")
    )
    assert f">{fastest['break']}</a> {fastest['rate_mm_per_day']:.4g} ± " in cells[9]
    assert re.sub("<[^>]+>", "", cells[7]).strip() == "1 (alarm)", "B1's open alarm"
    assert 'table class="breaks"' not in index
    page = client.get(f"/targets/{TARGET}")
    assert page.status_code == 200
    listed = re.findall(r'<td><a href="/targets/[^"]+/breaks/([^"]+)">', page.text)
    assert listed == list(breaks)
    scans = client.get(f"/api/targets/{TARGET}/scans").json()
    linked = re.findall(r'<a href="/scans/(\d+)"', page.text)
    assert [int(s) for s in linked] == [s["id"] for s in scans[: len(linked)]] and linked
    assert client.get("/targets/nope").status_code == 404


def test_the_index_reads_a_break_without_a_stored_summary_from_its_history(
    state: Path,
) -> None:
    """A break with no summary row (a store written by another tool): the index names the
    same breaks with the same figures as with the rows, as the target page computes them."""
    from sqlalchemy import text

    from crackwatch.daemon.web import overview

    store = open_store(state)
    try:
        kept = overview.measured_breaks(store)
        with store.session(write=True) as session:
            session.execute(text("DELETE FROM break_summaries"))
        assert overview.measured_breaks(store) == kept and kept[TARGET].count == 2
    finally:
        store.close()


def test_unknown_names_are_404(client: TestClient) -> None:
    assert client.get("/api/targets/nope/breaks").status_code == 404
    assert client.get(f"/api/targets/{TARGET}/breaks/B9/history").status_code == 404
    assert client.get(f"/targets/{TARGET}/breaks/B9").status_code == 404
    assert client.get("/scans/999").status_code == 404
    assert client.post("/api/alerts/999/ack", headers={"X-Requested-With": "t"}).status_code == 404


def test_openapi_describes_the_api(client: TestClient) -> None:
    doc = client.get("/api/openapi.json").json()
    for path in (
        "/api/targets",
        "/api/targets/{target}/breaks",
        "/api/targets/{target}/breaks/{label}/history",
        "/api/alerts",
        "/api/alerts/{alert_id}/ack",
    ):
        assert path in doc["paths"], path
    assert "post" in doc["paths"]["/api/alerts/{alert_id}/ack"]
    assert not any(p == "/" or p.startswith("/scans") for p in doc["paths"])
    assert client.get("/docs").status_code == 404  # Swagger UI would fetch from the internet


def test_api_ack_without_token(client: TestClient) -> None:
    alerts = client.get("/api/alerts").json()
    assert len(alerts) == 1 and alerts[0]["break"] == "B1" and alerts[0]["kind"] == "change"
    alert_id = alerts[0]["id"]
    # A plain cross-site form post carries no custom header: refused.
    assert client.post(f"/api/alerts/{alert_id}/ack").status_code == 403
    done = client.post(f"/api/alerts/{alert_id}/ack", headers={"X-Requested-With": "curl"})
    assert done.status_code == 200 and done.json()["id"] == alert_id
    assert client.get("/api/alerts").json() == []
    again = client.post(f"/api/alerts/{alert_id}/ack", headers={"X-Requested-With": "curl"})
    assert again.status_code == 409


def test_api_ack_with_token(token_client: TestClient) -> None:
    alert_id = token_client.get("/api/alerts").json()[0]["id"]
    url = f"/api/alerts/{alert_id}/ack"
    for headers in ({}, {"X-Requested-With": "x"}, {"Authorization": "Bearer wrong-token"}):
        answer = token_client.post(url, headers=headers)
        assert answer.status_code == 401 and TOKEN not in answer.text
    assert token_client.post(url, headers={"Authorization": f"Bearer {TOKEN}"}).status_code == 200
    assert token_client.get("/api/alerts").json() == []


def test_api_ack_token_header(token_client: TestClient) -> None:
    alert_id = token_client.get("/api/alerts").json()[0]["id"]
    answer = token_client.post(f"/api/alerts/{alert_id}/ack", headers={"X-Crackwatch-Token": TOKEN})
    assert answer.status_code == 200


def _csrf(page: str) -> str:
    found = re.search(r'name="csrf" value="([0-9a-f]+)"', page)
    assert found
    return found.group(1)


def test_page_ack_needs_the_csrf_token(client: TestClient) -> None:
    page = client.get("/")
    assert page.status_code == 200 and "Acknowledge" in page.text
    alert_id = client.get("/api/alerts").json()[0]["id"]
    forged = client.post(f"/alerts/{alert_id}/ack", data={"csrf": "0" * 64, "next": "/"})
    assert forged.status_code == 403
    other = TestClient(client.app)  # another browser: no cookie
    stolen = other.post(f"/alerts/{alert_id}/ack", data={"csrf": _csrf(page.text)})
    assert stolen.status_code == 403
    done = client.post(
        f"/alerts/{alert_id}/ack",
        data={"csrf": _csrf(page.text), "next": "//evil.example/"},
        follow_redirects=False,
    )
    assert done.status_code == 303 and done.headers["location"] == "/"
    assert "no open alerts" in client.get("/").text


def test_page_login_with_token(token_client: TestClient) -> None:
    page = token_client.get("/")
    assert "log in" in page.text
    alert_id = token_client.get("/api/alerts").json()[0]["id"]
    refused = token_client.post(
        f"/alerts/{alert_id}/ack", data={"csrf": _csrf(page.text)}, follow_redirects=False
    )
    assert refused.status_code == 303 and refused.headers["location"].startswith("/login")
    form = token_client.get("/login")
    bad = token_client.post("/login", data={"csrf": _csrf(form.text), "token": "nope"})
    assert bad.status_code == 403 and "not accepted" in bad.text
    good = token_client.post(
        "/login", data={"csrf": _csrf(form.text), "token": TOKEN}, follow_redirects=False
    )
    assert good.status_code == 303
    page = token_client.get("/")
    assert "log out" in page.text and TOKEN not in page.text
    done = token_client.post(
        f"/alerts/{alert_id}/ack", data={"csrf": _csrf(page.text)}, follow_redirects=False
    )
    assert done.status_code == 303
    assert token_client.get("/api/alerts").json() == []


def test_pages_show_plots(client: TestClient) -> None:
    index = client.get("/").text
    assert TARGET in index and f'href="/targets/{TARGET}"' in index
    target = client.get(f"/targets/{TARGET}").text
    assert f'href="/targets/{TARGET}/breaks/B1"' in target and "mm/day" in target
    page = client.get(f"/targets/{TARGET}/breaks/B1").text
    assert "<svg" in page and 'class="band"' in page and 'class="trend"' in page
    scan_id = client.get(f"/api/targets/{TARGET}/scans").json()[0]["id"]
    scan = client.get(f"/scans/{scan_id}").text
    assert 'class="depthmap"' in scan and 'data-break="B1"' in scan
    assert "data:image/png;base64," in scan


def test_foreign_host_header_is_refused(state: Path) -> None:
    store = open_store(state)
    app = create_app(AppSettings(store=store, state_dir=state))
    with TestClient(app, base_url="http://evil.example") as c:
        assert c.get("/api/targets").status_code == 400
    with TestClient(app, base_url="http://127.0.0.1:8080") as c:
        assert c.get("/api/targets").status_code == 200
    store.close()


def test_missing_scan_file_is_said_on_its_page(client: TestClient, state: Path) -> None:
    scan = client.get(f"/api/targets/{TARGET}/scans").json()[0]
    for f in (state / "scans" / TARGET).glob("*.ptx"):
        f.unlink()
    page = client.get(f"/scans/{scan['id']}")
    assert page.status_code == 200 and "no depth map" in page.text


# ---- guards and the command line ---------------------------------------------------------


def test_loopback() -> None:
    assert all(map(is_loopback, ("127.0.0.1", "127.1.2.3", "::1", "[::1]", "localhost")))
    assert not any(map(is_loopback, ("0.0.0.0", "::", "192.0.2.1", "example.org")))
    check_bind("127.0.0.1", None)
    check_bind("0.0.0.0", TOKEN)
    with pytest.raises(InputError, match=r"refusing to listen on 0\.0\.0\.0 without --token-file"):
        check_bind("0.0.0.0", None)


def test_forged_cookie_is_no_session() -> None:
    guard = Guard(TOKEN)
    session, cookie = guard.new_session(authed=False)
    assert guard.session(cookie) == session
    nonce, _, signature = cookie.split(".")
    assert guard.session(f"{nonce}.1.{signature}") is None
    assert guard.session("garbage") is None
    assert Guard(TOKEN).session(cookie) is None  # another server's key


def test_token_file_rules(tmp_path: Path) -> None:
    good = tmp_path / "token"
    good.write_text(TOKEN + "\n")
    good.chmod(0o600)
    assert read_token(good) == TOKEN
    cases = {
        "short": ("abc\n", 0o600, "at least 16"),
        "two": (f"{TOKEN}\nmore\n", 0o600, "one line"),
        "open": (TOKEN, 0o644, "readable by others"),
    }
    for name, (text, mode, problem) in cases.items():
        path = tmp_path / name
        path.write_text(text)
        path.chmod(mode)
        with pytest.raises(InputError, match=problem) as err:
            read_token(path)
        assert TOKEN not in str(err.value)
    with pytest.raises(InputError, match="cannot read the token file"):
        read_token(tmp_path / "missing")


def _serve(argv: list[str], capsys: pytest.CaptureFixture[str]) -> tuple[int, str]:
    code = main(["serve", *argv])
    return code, capsys.readouterr().err


def test_serve_refuses_bad_input(
    filled: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    code, err = _serve(["--state-dir", str(filled), "--host", "0.0.0.0"], capsys)
    assert code == 2 and "refusing to listen on 0.0.0.0 without --token-file" in err
    assert len(err.strip().splitlines()) == 1
    code, err = _serve(["--state-dir", str(tmp_path / "empty")], capsys)
    assert code == 2 and "no crackwatch database here" in err
    code, err = _serve(["--state-dir", str(filled), "--token-file", str(tmp_path / "no")], capsys)
    assert code == 2 and "cannot read the token file" in err
    code, err = _serve(["--state-dir", str(filled), "--port", "70000"], capsys)
    assert code == 2 and "--port must be 0..65535" in err
    with socket.socket() as busy:
        busy.bind(("127.0.0.1", 0))
        busy.listen(1)
        port = busy.getsockname()[1]
        code, err = _serve(["--state-dir", str(filled), "--port", str(port)], capsys)
    assert code == 2 and f"cannot listen on 127.0.0.1:{port}" in err


def test_schedule_shows_next_scan_and_overdue(state: Path) -> None:
    for client in _client(state, intervals_s={TARGET: 86400.0}):
        target = client.get("/api/targets").json()[0]
        assert target["next_scan"] == "2026-12-07T10:00:00+00:00"
        # The last scan is days old by now: the page says so even with no daemon running.
        assert target["overdue"] is True
        assert "no scan for" in client.get("/").text


def test_a_fleet_target_named_site_slash_target_is_served(tmp_path: Path) -> None:
    """Fleets name targets `site/target`: the slash stays a slash in the page's links."""
    from crackwatch.daemon.measure.breaks import MeasuredBreak
    from crackwatch.daemon.store import record_measurements, record_scan

    state = tmp_path / "state"
    store = open_store(state)
    upgrade(store)
    x = np.linspace(0.0, 0.2, 11)
    line = np.column_stack([x, np.zeros_like(x), np.zeros_like(x)])
    when = dt.datetime(2026, 12, 1, tzinfo=dt.UTC)
    for day in range(3):
        at = when + dt.timedelta(days=day)
        scan = record_scan(store, KeptScan("bridge/pier-3", at, f"s{day}", f"{day:064}", 1, None))
        crack = MeasuredBreak(line, np.full(11, 0.002), 1e-4, 0.2, 0.004, 300)
        record_measurements(store, scan, [crack])
    store.close()
    for client in _client(state):
        index = client.get("/")
        assert index.status_code == 200 and 'href="/targets/bridge/pier-3"' in index.text
        page = client.get("/targets/bridge/pier-3")
        assert page.status_code == 200 and 'href="/targets/bridge/pier-3/breaks/B1"' in page.text
        assert client.get("/targets/bridge/pier-3/breaks/B1").status_code == 200
        (b1,) = client.get("/api/targets/bridge/pier-3/breaks").json()
        assert b1["break"] == "B1" and b1["measurements"] == 3
        rows = client.get("/api/targets/bridge/pier-3/breaks/B1/history").json()
        assert [r["target"] for r in rows] == ["bridge/pier-3"] * 3
        assert client.get("/api/targets/bridge/pier-3/scans").status_code == 200
        assert client.get("/api/targets/bridge/pier-9/breaks").status_code == 404


def test_a_break_page_summary_is_its_entry_in_the_targets_list(state: Path) -> None:
    """The break page's summary is its entry in the list, and both are the history's."""
    from summarycheck import assert_summaries_match

    from crackwatch.daemon.store import break_history
    from crackwatch.daemon.web import queries

    store = open_store(state)
    try:
        # The daemon's cycles kept a summary row for every break.
        assert assert_summaries_match(store) == 2
        listed = queries.break_summaries(store, TARGET)
        assert len(listed) == 2
        for entry in listed:
            assert queries.break_summary(store, TARGET, entry.label) == entry
            series = break_history(store, TARGET, entry.label)
            assert entry.rate == series.trend().rate_fit()
            assert entry.width_mm == float(series.width_mm[-1])
    finally:
        store.close()


def test_health_alerts_and_the_stored_schedule_in_the_api(state: Path) -> None:
    from crackwatch.daemon.store.cycles import fail_cycle, start_cycle
    from crackwatch.daemon.store.health import HealthSettings, set_schedule, update_health

    store = open_store(state)
    set_schedule(store, TARGET, 86400.0, 2.0)  # as the daemon wrote it before it died
    for _ in range(3):
        fail_cycle(store, start_cycle(store, TARGET), "no answer from the scanner", attempts=3)
    update_health(store, TARGET, HealthSettings())
    store.close()
    for client in _client(state):
        target = client.get("/api/targets").json()[0]
        assert target["interval_s"] == 86400.0 and target["overdue"] is True
        alerts = {a["kind"]: a for a in client.get("/api/alerts").json()}
        assert {"no_scan", "unreachable", "change"} <= alerts.keys()
        for kind in ("no_scan", "unreachable"):
            assert alerts[kind]["break"] is None and alerts[kind]["level"] == "alarm"
        assert alerts["unreachable"]["scanner"] == "sim-hds7000", "the last scan's scanner"
        assert alerts["no_scan"]["unit"] == "intervals"
        page = client.get("/").text
        assert 'data-kind="no_scan"' in page and 'data-kind="unreachable"' in page
        ack = client.post(
            f"/api/alerts/{alerts['unreachable']['id']}/ack", headers={"X-Requested-With": "t"}
        )
        assert ack.status_code == 200


def test_history_comes_in_pages(client: TestClient) -> None:
    url = f"/api/targets/{TARGET}/breaks/B1/history"
    whole = client.get(url).json()
    assert len(whole) == DAYS
    pages, link, params = [], None, {"limit": 4}
    while True:
        response = client.get(link or url, params=None if link else params)
        assert response.status_code == 200
        pages.append(response.json())
        found = re.match(r'<(.+)>; rel="next"', response.headers.get("link", ""))
        if found is None:
            assert "x-next-after" not in response.headers
            break
        assert response.headers["x-next-after"] == pages[-1][-1]["time"]
        link = found.group(1)
    assert [len(p) for p in pages] == [4, DAYS - 4]
    assert [r for p in pages for r in p] == whole
    after = client.get(url, params={"after": whole[1]["time"], "limit": 2}).json()
    assert after == whole[2:4]
    for bad in ({"limit": 0}, {"limit": 10_001}, {"after": "yesterday"}):
        assert client.get(url, params=bad).status_code == 422, bad
    doc = client.get("/api/openapi.json").json()
    described = doc["paths"]["/api/targets/{target}/breaks/{label}/history"]["get"]
    assert {"since", "until", "after", "limit"} <= {p["name"] for p in described["parameters"]}
    assert {"Link", "X-Next-After"} <= set(described["responses"]["200"]["headers"])


def test_a_break_page_reads_its_latest_measurements(
    client: TestClient, monkeypatch: pytest.MonkeyPatch
) -> None:
    from crackwatch.daemon.web import app as app_module

    monkeypatch.setattr(app_module, "PAGE_MEASUREMENTS", 3)
    page = client.get(f"/targets/{TARGET}/breaks/B1").text
    assert f"the plot shows the latest 3 of {DAYS} measurements" in page
    # The table lists those three, newest first; the figures are the whole history's.
    history = client.get(f"/api/targets/{TARGET}/breaks/B1/history").json()
    scans = re.findall(r'<td><a href="/scans/(\d+)">', page)
    assert [int(s) for s in scans] == [r["scan"] for r in history[::-1][:3]]
    (b1,) = [b for b in client.get(f"/api/targets/{TARGET}/breaks").json() if b["break"] == "B1"]
    assert b1["measurements"] == DAYS and f"over {DAYS} measurements" in page


def test_a_break_with_an_open_alert_says_its_level(client: TestClient) -> None:
    breaks = {b["break"]: b for b in client.get(f"/api/targets/{TARGET}/breaks").json()}
    assert breaks["B1"]["alert"] == "alarm" and breaks["B2"]["alert"] is None
    alert_id = client.get("/api/alerts").json()[0]["id"]
    client.post(f"/api/alerts/{alert_id}/ack", headers={"X-Requested-With": "t"})
    breaks = {b["break"]: b for b in client.get(f"/api/targets/{TARGET}/breaks").json()}
    assert breaks["B1"]["alert"] is None
