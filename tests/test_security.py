"""The attacks of the wave-2 security review, reproduced as described and now refused: job
inputs that widen what is served or delete what must survive, DNS rebinding and cross-site
calls, password guessing, a frozen worker finishing a job another worker took over, and
settings that are not what they claim to be."""

import http.client
import json
import os
import signal
import sqlite3
import subprocess
import sys
import time
import urllib.parse

import pytest

from curator.app import jobs as app_jobs
from curator.app.services import is_allowed, open_services
from curator.jobs import run_worker, submit
from curator.stages.export.stage import ExportError
from curator.stages.register import RegisterConfig
from curator.stages.registry import run_stage
from curator.store import Store
from pipeline.config import ConfigError, from_dict
from tests.conftest import REPO, assert_same_stores, copy_store, query, run_cli
from tests.test_app import free_port


@pytest.fixture
def store(views_store, tmp_path):
    """A private copy of the registered small store, in its own folder."""
    os.makedirs(tmp_path / "store")
    return copy_store(views_store[0], str(tmp_path / "store" / "s.db"))


# -- 1. an ingest job widens nothing -------------------------------------------------------


def test_an_ingest_job_outside_the_data_folders_is_refused(store):
    with pytest.raises(ConfigError, match="archive /etc is outside the allowed data folders"):
        submit(store, "ingest", archive="/etc")
    sv = open_services(store.path)
    said = app_jobs.start_job(sv, "ingest", "{}", json.dumps({"archive": "/etc"}))
    assert said.startswith("**Not started:**") and "outside" in said
    assert not store.jobs()  # nothing was queued


def test_rows_a_job_wrote_never_widen_what_is_served(store):
    store.add_cameras([("etc", "/etc/ssl")])  # as a (pre-fix) malicious ingest would leave
    sv = open_services(store.path)  # ... and a restarted server
    assert not is_allowed(sv, "/etc/shadow") and not is_allowed(sv, "/etc/ssl/x")
    assert all(not a.startswith("/etc") for a in sv.allowed)


# -- 2. an export job deletes nothing it must not --------------------------------------------


@pytest.mark.parametrize(
    "target",
    [
        "{store}",
        "{store}/..",
        "/etc/amos",
        "../../x",
        "{cache}/export",
        "{archive}",
        "{archive}/new",
    ],
)
def test_export_targets_that_could_destroy_data_are_refused(store, target):
    folder = os.path.dirname(store.path)
    archive = os.path.dirname(store.cameras()[0].root)
    out = target.format(
        store=folder, cache=os.path.splitext(store.path)[0] + ".cache", archive=archive
    )
    before = sorted(os.listdir(folder))
    with pytest.raises(ConfigError, match="refused|must lie inside|outside"):
        submit(store, "export", out=out, overwrite=True)
    assert sorted(os.listdir(folder)) == before and os.path.exists(store.path)


def test_overwrite_replaces_only_an_export(store, tmp_path):
    folder = os.path.dirname(store.path)
    precious = os.path.join(folder, "thesis")
    os.makedirs(precious)
    with open(os.path.join(precious, "chapter1.tex"), "w") as f:
        f.write("keep me")
    with pytest.raises(ExportError, match="not an export of this tool"):
        run_stage(store, "export", out=precious, overwrite=True)  # the CLI path too
    assert open(os.path.join(precious, "chapter1.tex")).read() == "keep me"
    with pytest.raises(ExportError, match="it is the store's folder"):
        run_stage(store, "export", out=folder, overwrite=True)
    assert os.path.exists(store.path)
    out = os.path.join(folder, "export")
    run_stage(store, "export", out=out)
    run_stage(store, "export", out=out, overwrite=True)  # an export may replace an export
    assert os.path.exists(os.path.join(out, "manifest.json"))
    jid = submit(store, "export", out=out, overwrite=True)  # inside the store's folder: ok
    assert store.job(jid).params["out"] == out


# -- 3. DNS rebinding, cross-site calls, password guessing -----------------------------------


@pytest.fixture
def live(store):
    from curator.app import serve

    demo, url = serve(
        open_services(store.path), port=free_port(), block=False, auth=("ana", "s3cret")
    )
    yield urllib.parse.urlsplit(url)
    demo.close()


def _request(url, method, path, headers=None, body=None):
    conn = http.client.HTTPConnection(url.hostname, url.port, timeout=30)
    conn.request(method, path, body=body, headers=headers or {})
    r = conn.getresponse()
    r.read()
    conn.close()
    return r.status


def test_foreign_hosts_and_origins_are_refused(live):
    own = f"127.0.0.1:{live.port}"
    assert _request(live, "GET", "/", {"Host": own}) == 200
    assert _request(live, "GET", "/", {"Host": f"localhost:{live.port}"}) == 200
    assert _request(live, "GET", "/", {"Host": "evil.example"}) == 403
    assert _request(live, "GET", "/gradio_api/info", {"Host": f"evil.example:{live.port}"}) == 403
    form = "username=ana&password=s3cret"
    headers = {"Host": own, "Content-Type": "application/x-www-form-urlencoded"}
    assert (
        _request(live, "POST", "/login", {**headers, "Origin": "http://evil.example"}, form) == 403
    )
    assert _request(live, "POST", "/login", {**headers, "Origin": "null"}, form) == 403
    assert _request(live, "POST", "/login", {**headers, "Origin": f"http://{own}"}, form) == 200


def test_logins_are_rate_limited_per_client(live):
    headers = {
        "Host": f"127.0.0.1:{live.port}",
        "Content-Type": "application/x-www-form-urlencoded",
    }
    codes = [
        _request(live, "POST", "/login", headers, f"username=ana&password=guess{i}")
        for i in range(8)
    ]
    assert codes[:5] == [400] * 5 and set(codes[5:]) == {429}
    # even the right password waits out the window: guessing gains nothing
    assert _request(live, "POST", "/login", headers, "username=ana&password=s3cret") == 429


# -- 4. a frozen worker is fenced ------------------------------------------------------------


def _stop_outside_a_transaction(proc, db):
    """SIGSTOP `proc` at a moment it holds no write lock (else the test would only measure
    SQLite's busy timeout)."""
    for _ in range(50):
        os.kill(proc.pid, signal.SIGSTOP)
        try:
            conn = sqlite3.connect(db, timeout=0.3)
            conn.execute("BEGIN IMMEDIATE")
            conn.rollback()
            conn.close()
            return
        except sqlite3.OperationalError:
            os.kill(proc.pid, signal.SIGCONT)
            time.sleep(0.05)
    raise AssertionError("the worker never left its transaction")


def test_a_frozen_worker_cannot_finish_a_job_taken_over(views_store, tmp_path):
    db, clean = str(tmp_path / "s.db"), str(tmp_path / "clean.db")
    store = copy_store(views_store[0], db)
    copy_store(views_store[0], clean)
    redo = {"ecc": {"iterations": 29}}  # new settings: every view is registered again
    run_stage(Store(clean), "register", from_dict(RegisterConfig, redo))  # uninterrupted
    jid = submit(store, "register", redo, on_orphan="requeue")
    a = subprocess.Popen(
        [sys.executable, "-m", "curator", "worker", "--db", db, "--once", "--stale", "1000"],
        cwd=REPO,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )
    try:
        t0 = time.time()
        while not store.job(jid).progress:  # A has registered a view or more
            assert store.job(jid).state in ("queued", "running"), store.job(jid)
            assert time.time() - t0 < 120, "worker A never made progress"
            time.sleep(0.1)
        _stop_outside_a_transaction(a, db)
        time.sleep(3)  # A's heartbeat goes stale
        assert run_worker(db, once=True, stale_s=2) == 1  # B reaps, reclaims and finishes
        job = store.job(jid)
        assert (job.state, job.attempts) == ("done", 2)
    finally:
        os.kill(a.pid, signal.SIGCONT)
    out, _ = a.communicate(timeout=120)
    assert a.returncode == 0, out
    assert "taken over" in out
    runs = query(store, "SELECT * FROM stage_runs WHERE stage = 'register'")
    assert len(runs) == len(
        query(Store(clean), "SELECT * FROM stage_runs WHERE stage = 'register'")
    )  # A added no row of its own
    job = store.job(jid)
    assert job.state == "done" and job.worker.endswith(f":{os.getpid()}")  # B's
    assert_same_stores(db, clean, tables=("views", "view_images", "stage_state"))


# -- 5. settings are what they claim to be ---------------------------------------------------


@pytest.mark.parametrize(
    "config, inputs, message",
    [
        ({"thresholds": {"min_lap_var": float("nan")}}, {}, "min_lap_var must be a finite"),
        ({"thresholds": {"min_lap_var": "150"}}, {}, "min_lap_var must be a number"),
        ({"thresholds": "abc"}, {}, "thresholds must be a section"),
        ({}, {"workers": -5}, "workers must be a whole number from 1"),
        ({}, {"workers": 10**9}, "workers must be a whole number from 1"),
        ({}, {"workers": "2"}, "workers must be a whole number"),
        ({}, {"archive": "/tmp"}, "filter takes no input.*archive"),
    ],
)
def test_job_settings_are_checked_at_submit(store, config, inputs, message):
    with pytest.raises(ConfigError, match=message):
        submit(store, "filter", config, **inputs)
    sv = open_services(store.path)
    said = app_jobs.start_job(sv, "filter", json.dumps(config), json.dumps(inputs))
    assert said.startswith("**Not started:**")
    assert not store.jobs()


def test_cli_refuses_what_jobs_refuse(tmp_path):
    r = run_cli("filter", "--db", tmp_path / "s.db", "--set", "thresholds.min_lap_var=NaN")
    assert r.returncode == 2 and "Traceback" not in r.stderr
    r = run_cli("ingest", tmp_path / "a", "--db", tmp_path / "missing" / "s.db")
    assert r.returncode == 2 and "Traceback" not in r.stderr
