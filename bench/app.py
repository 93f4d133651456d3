"""Responsiveness of the review app on a large store: 10 000 views, 1 000 000 images.

The store is synthetic (rows only; every camera reuses the files of one demo camera, so the
thumbnails exist once) and built through the Store API, then kept in /tmp for reruns. Prints:
  - a page of 200 view thumbnails: the handler (query by key + thumbnail lookup) and the
    HTTP fetch of its 200 thumbnail files from the running app (target < 300 ms);
  - "accept and show the next view": decision + next id + the whole view page (< 150 ms);
  - key `a` to the next view painted in Chromium (target p95 < 300 ms), skipped with a note
    where /usr/bin/chromium is missing;
  - the Host/Origin guard's cost per request (target < 5 % of a thumbnail request);
  - the page and accept again while a training job (the worker's niced `python -m trainer
    train` child on the demo export, all cores) saturates the CPU (target: page < 300 ms).

Usage: python -m bench.app [DEMO_STORE] [--quick]   (default demo/store.db, after `make demo`;
--quick: a one-camera demo store made by the real stages on a generated archive in a
temporary folder, a 200-view store of rows, fewer repetitions, no Chromium, no training)
"""

from __future__ import annotations

import argparse
import http.client
import json
import os
import shutil
import socket
import statistics
import subprocess
import sys
import tempfile
import time
import urllib.parse
import urllib.request
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass

import numpy as np
from gradio_client import Client
from starlette.staticfiles import StaticFiles

from bench.core import Figure, bench_main, stderr
from curator.app import grid, review, serve
from curator.app.guard import RequestGuard, allowed_names
from curator.app.services import open_services
from curator.stages.export.stage import FILES
from curator.stages.registry import run_stage
from curator.store import Store
from curator.store.results import MemberRefinement, NewMember, NewView, ViewOutcome
from curator.store.types import INTENSITY
from curator.workspace import Workspace
from pipeline.archive import ImageRecord
from pipeline.synth.archive import SynthConfig, generate_archive
from trainer.rundir import RunDir

NAME = "app"
DEFAULT = "demo/store.db"
BIG = "/tmp/amos-bench-1m.db"
CHROMIUM = "/usr/bin/chromium"
# one good camera of 20 images: the smallest archive whose stages give a registered view
QUICK_ARCHIVE = SynthConfig(
    cameras=1, images_per_camera=20, seed=1, corrupt_rate=0, kinds=("static",)
)


@dataclass(frozen=True)
class Size:
    """How big the store of rows is and how often each figure is timed."""

    cameras: int = 10_000
    per_camera: int = 100
    view_size: int = 50
    handler: int = 20  # repetitions of the handler timings
    http: int = 5  # of the fetches over HTTP (the serial ones get 3)
    page: int = 10  # of the one-payload page through gradio_client
    accept: int = 20  # decisions timed
    guard: int = 100_000  # guarded requests timed
    browser: bool = True  # Chromium keyboard triage
    training: bool = True  # the figures while a training job runs


FULL = Size()
QUICK = Size(
    cameras=200, handler=3, http=1, page=2, accept=5, guard=10_000, browser=False, training=False
)


def build(
    demo_db: str,
    big: str,
    cameras: int = FULL.cameras,
    per_camera: int = FULL.per_camera,
    view_size: int = FULL.view_size,
) -> None:
    """Write a store of rows at `big`: `cameras` cameras of `per_camera` images, each with
    one registered view of `view_size` members, all reusing the files, mask and geometry of
    the first view of `demo_db`."""
    demo = Store(demo_db)
    view = demo.views(status="auto")[0]
    members = demo.view_members(view.id)
    root, (width, height) = members[0].root, members[0].size
    files = [m.path for m in members]
    store = Store(big + ".tmp")
    H = np.eye(3)
    store.add_cameras([(f"{c:08d}", root) for c in range(cameras)])
    for c in range(cameras):
        cam = f"{c:08d}"
        store.add_images(
            cam,
            [
                ImageRecord(
                    files[i] if i < len(files) else f"extra/{i}.jpg",
                    None,
                    width,
                    height,
                    "JPEG",
                    1,
                    1,
                    None,
                    None,
                )
                for i in range(per_camera)
            ],
        )
        ids = [im.id for im in store.camera_images(cam)][:view_size]
        members = tuple(NewMember(i, H, 500, 0.0, 0.0, None, None) for i in ids)
        new = NewView(ids[0], "auto", None, view_size, members)
        store.save_views(
            cam, [new], "bench", {"clusters": 1, "singletons": 0, "kept": 1, "images": 100}
        )
        vid = store.views(camera_id=cam)[0].id
        store.save_registration(
            vid,
            [
                MemberRefinement(i, H, 0.9 + (i % 97) / 1000, 0.1, "ok", None, INTENSITY)
                for i in ids
            ],
            ViewOutcome("auto", None, True, view.mask_path, view_size, 0.9 + (c % 89) / 1000),
            "bench",
        )
        if c % 1000 == 999:
            stderr(f"  built {c + 1} cameras")
    store.close()  # the last connection checkpoints the WAL into the file before the rename
    os.replace(big + ".tmp", big)


def quick_demo_store(folder: str) -> str:
    """A demo-like store in `folder`: the real stages (ingest to register) on a generated
    one-camera archive; returns its path."""
    archive, db = os.path.join(folder, "archive"), os.path.join(folder, "store.db")
    generate_archive(archive, QUICK_ARCHIVE)
    store = Store(db)
    run_stage(store, "ingest", archive=archive)
    for stage in ("filter", "cluster", "views", "register"):
        run_stage(store, stage)
    if not store.views(status="auto"):
        raise SystemExit("the quick archive gave no registered view")
    return db


def timed(fn, n=20):
    times = []
    for _ in range(n):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times) * 1e3


def run(quick: bool = False, demo_db: str | None = None) -> list[Figure]:
    """Measure the app on a store of rows built from `demo_db` (default demo/store.db, the
    1 000 000-image store kept in /tmp; with `quick`, small stores in a temporary folder);
    prints the lines and returns the figures."""
    size = QUICK if quick else FULL
    with tempfile.TemporaryDirectory() as tmp:
        if quick:
            demo_db = demo_db or quick_demo_store(tmp)
            big = os.path.join(tmp, "big.db")
            view_size = len(
                Store(demo_db).view_members(Store(demo_db).views(status="auto")[0].id)
            )  # every member a real file: no thumbnails to miss
            size = Size(**{**QUICK.__dict__, "view_size": min(view_size, QUICK.view_size)})
        else:
            demo_db, big = demo_db or DEFAULT, BIG
        if not os.path.exists(demo_db):
            raise SystemExit(f"{demo_db} not found: run `make demo` first (or --quick)")
        if not os.path.exists(big):
            stderr(f"building {big}{'' if quick else ' (once)'} ...")
            build(demo_db, big, size.cameras, size.per_camera, size.view_size)
        return _measure(demo_db, big, size)


def _measure(demo_db: str, big: str, size: Size) -> list[Figure]:
    # the demo cache holds the thumbnails/previews of the reused files
    cache = os.path.splitext(os.path.abspath(demo_db))[0] + ".cache"
    big_cache = os.path.splitext(big)[0] + ".cache"
    if not os.path.exists(big_cache):
        os.symlink(cache, big_cache)
    # the big store reuses the demo's camera folder: allow its archive to be served
    demo_root = Store(demo_db).cameras("kept")[0].root
    Store(big).add_data_root(os.path.realpath(os.path.dirname(demo_root)), "bench")
    sv = open_services(big)
    counts = sv.store.counts()
    print(
        f"store: {counts['views']} views, {counts['images']} images, "
        f"{counts['view_images']} view images"
    )
    mid = sv.store.view_page("to review", limit=1, after=(size.cameras // 2,))[0].id
    grid.grid_page(sv, "to review", "any", "id")  # thumbnails exist from here on
    t_first = timed(lambda: grid.grid_page(sv, "to review", "any", "id"), size.handler)
    t_mid = timed(lambda: grid.grid_page(sv, "to review", "any", "id", [mid]), size.handler)
    t_q = timed(
        lambda: grid.grid_page(sv, "to review", "any", "quality", [0.95, mid]), size.handler
    )
    items = grid.grid_page(sv, "to review", "any", "id")[0]

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    demo, url = serve(sv, port=port, block=False)
    keys, busy = None, None
    try:
        host = urllib.parse.urlparse(url)

        # The peer: the same files from a bare Starlette StaticFiles route in the same server.
        thumbs = os.path.join(sv.workspace.cache, "thumbs")
        demo.server_app.mount("/bare", StaticFiles(directory=thumbs), name="bare")

        def fetch(paths, bare=False):  # one kept-alive connection, as a browser holds them
            conn = http.client.HTTPConnection(host.hostname, host.port)
            for path in paths:
                conn.request(
                    "GET",
                    f"/bare/{os.path.relpath(path, thumbs)}"
                    if bare
                    else f"/gradio_api/file={urllib.parse.quote(path)}",
                )
                resp = conn.getresponse()
                assert resp.status == 200, resp.status
                resp.read()
            conn.close()

        paths = [p for p, _ in items]

        def fetch_serial():
            fetch(paths)

        def fetch_like_a_browser():  # 6 connections per host, as browsers use
            with ThreadPoolExecutor(6) as pool:
                list(pool.map(fetch, [paths[k::6] for k in range(6)]))

        serial_n = 3 if size.http > 1 else 1
        t_serial = timed(fetch_serial, serial_n)
        t_http = timed(fetch_like_a_browser, size.http)
        t_bare = timed(lambda: fetch(paths, bare=True), serial_n)
        # What the app does: one HTML payload per page with the thumbnails inlined.
        client = Client(url, verbose=False)
        payload = client.predict("to review", "any", "id", api_name="/views_page")
        t_page = timed(
            lambda: client.predict("to review", "any", "id", api_name="/views_page"), size.page
        )
        if size.browser and os.path.exists(CHROMIUM):
            keys = keyboard_triage(url, mid + 300)
        if size.training:
            trainer = start_training(demo_db)
            try:
                cpu0, w0 = cpu_seconds(trainer.pid), time.perf_counter()
                t_page_busy = timed(
                    lambda: client.predict("to review", "any", "id", api_name="/views_page"),
                    size.page,
                )
                busy_views = iter(
                    v.id for v in sv.store.view_page("to review", limit=40, after=(mid + 100,))
                )
                t_acc_busy = timed(lambda: accept_next(sv, busy_views), size.accept)
                load = (cpu_seconds(trainer.pid) - cpu0) / (time.perf_counter() - w0)
                busy = t_page_busy, t_acc_busy, load
            finally:
                trainer.terminate()
                trainer.wait()
    finally:
        demo.close()
    n_thumbs = len(paths)
    print(f"page of {n_thumbs} views, handler (first page)   {t_first:7.1f} ms")
    print(f"page of {n_thumbs} views, handler (middle, by id) {t_mid:6.1f} ms")
    print(f"page of {n_thumbs} views, handler (by quality)  {t_q:7.1f} ms")
    print(f"{n_thumbs} thumbnails over HTTP, 1 connection   {t_serial:7.1f} ms")
    print(f"{n_thumbs} thumbnails over HTTP, 6 connections  {t_http:7.1f} ms")
    print(
        f"  peer: bare StaticFiles, 1 connection   {t_bare:7.1f} ms  "
        f"(the app's file route costs {t_serial / t_bare:.2f}x of it)"
    )
    t_html = timed(lambda: grid.grid_html(sv, "to review", "any", "id"), size.handler)
    print(f"one-payload page, handler (query + inlining) {t_html:5.1f} ms")
    print(
        f"one-payload page over HTTP (gradio_client) {t_page:6.1f} ms  (target < 300; "
        f"{t_page / 300:.2f}x of it; {len(payload) / 1e6:.1f} MB, {payload.count('amos-tile')} "
        f"tiles) <- what the app serves"
    )
    store = f"{counts['views']} views, {counts['images']} images"
    figs = [
        Figure(
            NAME, "page of views, handler (first page)", t_first, "ms", f"{n_thumbs} of {store}"
        ),
        Figure(NAME, "page of views, handler (middle, by id)", t_mid, "ms"),
        Figure(NAME, "page of views, handler (by quality)", t_q, "ms"),
        Figure(
            NAME,
            "thumbnails over HTTP, 1 connection",
            t_serial,
            "ms",
            f"bare StaticFiles {t_bare:.1f} ms",
            t_serial / t_bare,
        ),
        Figure(NAME, "thumbnails over HTTP, 6 connections", t_http, "ms", f"{n_thumbs} files"),
        Figure(NAME, "one-payload page, handler (query + inlining)", t_html, "ms"),
        Figure(
            NAME,
            "one-payload page over HTTP (gradio_client)",
            t_page,
            "ms",
            f"limit 300 ms; {len(payload) / 1e6:.1f} MB, {payload.count('amos-tile')} tiles",
            t_page / 300,
            "value < 300",
        ),
    ]

    views = iter(v.id for v in sv.store.view_page("to review", limit=40, after=(mid,)))
    t_acc = timed(lambda: accept_next(sv, views), size.accept)
    print(
        f"accept + show next view                  {t_acc:7.1f} ms  (target < 150; "
        f"{t_acc / 150:.2f}x of it)"
    )
    figs.append(
        Figure(
            NAME, "accept + show next view", t_acc, "ms", "limit 150 ms", t_acc / 150, "value < 150"
        )
    )
    if keys:
        keys_ms = sorted(1e3 * k for k in keys)
        p95 = keys_ms[min(len(keys_ms) - 1, round(0.95 * (len(keys_ms) - 1)))]
        per_minute = 60_000 / statistics.mean(keys_ms)
        print(
            f"key a -> next view painted (Chromium)    {statistics.median(keys_ms):7.1f} ms "
            f"median, {p95:.1f} ms p95 over {len(keys_ms)} (target p95 < 300; "
            f"{p95 / 300:.2f}x of it); {per_minute:.0f} decisions per minute pressing at once"
        )
        figs += [
            Figure(
                NAME,
                "key a -> next view painted (Chromium), median",
                statistics.median(keys_ms),
                "ms",
                f"{len(keys_ms)} keys, 1440x900",
            ),
            Figure(
                NAME,
                "key a -> next view painted (Chromium), p95",
                p95,
                "ms",
                "limit 300 ms",
                p95 / 300,
                "value < 300",
            ),
            Figure(NAME, "decisions per minute pressing at once", per_minute, "/min"),
        ]
    elif size.browser:
        print(f"key a -> next view painted (Chromium)    not measured: {CHROMIUM} is missing")
    g, bare = guard_cost_us(size.guard)
    per_file = t_serial / len(paths) * 1e3
    share = (g - bare) / per_file
    print(
        f"Host/Origin guard per request            {g - bare:7.2f} µs  ({share:.2%} "
        f"of one thumbnail request, {per_file:.0f} µs; target < 5 %)"
    )
    figs.append(
        Figure(
            NAME,
            "Host/Origin guard per request",
            g - bare,
            "µs",
            f"one thumbnail request {per_file:.0f} µs",
            share,
            "ratio < 0.05",
        )
    )
    if busy:
        t_page_busy, t_acc_busy, load = busy
        print(
            f"while training runs (the trainer used {load:.2f} of {os.cpu_count()} cores "
            "meanwhile):"
        )
        print(
            f"  one-payload page over HTTP             {t_page_busy:7.1f} ms  (target < 300; "
            f"idle {t_page:.1f} ms, {t_page_busy / t_page:.2f}x)"
        )
        print(
            f"  accept + show next view                {t_acc_busy:7.1f} ms  (idle "
            f"{t_acc:.1f} ms, {t_acc_busy / t_acc:.2f}x)"
        )
        figs += [
            Figure(
                NAME,
                "while training: one-payload page over HTTP",
                t_page_busy,
                "ms",
                f"idle {t_page:.1f} ms; trainer on {load:.2f} cores",
                t_page_busy / t_page,
                "value < 300",
            ),
            Figure(
                NAME,
                "while training: accept + show next view",
                t_acc_busy,
                "ms",
                f"idle {t_acc:.1f} ms",
                t_acc_busy / t_acc,
            ),
        ]
    return figs


def keyboard_triage(url: str, first: int, n: int = 30) -> list[float]:
    """Seconds from pressing `a` to the next view painted (its marker changed and both
    images of the slider decoded), in Chromium at 1440x900, `n` times in a row, a reviewer
    pressing again as soon as a view is painted."""
    from playwright.sync_api import sync_playwright

    painted = """(prev) => { const m = document.querySelector('#view-url [data-q]');
        if (!m || m.getAttribute('data-q') === prev) return false;
        const imgs = Array.from(document.querySelectorAll('#slider img'));
        return imgs.length > 0 && imgs.every(i => i.complete && i.naturalWidth > 0); }"""
    marker = "() => document.querySelector('#view-url [data-q]').getAttribute('data-q')"
    times = []
    with sync_playwright() as p:
        browser = p.chromium.launch(
            executable_path="/usr/bin/chromium", args=["--headless", "--no-sandbox"]
        )
        page = browser.new_page(viewport={"width": 1440, "height": 900})
        page.goto(f"{url}?view={first}")
        page.wait_for_function(painted, arg="", timeout=60_000)
        page.locator("#view-header").click()
        for _ in range(n):
            prev = page.evaluate(marker)
            t0 = time.perf_counter()
            page.keyboard.press("a")
            try:
                page.wait_for_function(painted, arg=prev, timeout=10_000, polling="raf")
            except Exception:  # a key that never led to a painted view counts as 10 s
                page.locator("#view-header").click()
            times.append(time.perf_counter() - t0)
        browser.close()
    return times


def guard_cost_us(n: int = 100_000) -> tuple[float, float]:
    """(µs per request through `RequestGuard`, µs for the same request without it), on a
    typical browser request's headers, with a do-nothing app behind."""
    import asyncio

    async def inner(scope, receive, send):
        await send({"type": "http.response.start", "status": 200, "headers": []})
        await send({"type": "http.response.body", "body": b""})

    headers = [
        (b"host", b"127.0.0.1:7860"),
        (b"user-agent", b"Mozilla/5.0 " + b"x" * 60),
        (b"accept", b"*/*"),
        (b"accept-encoding", b"gzip, br"),
        (b"cookie", b"a" * 100),
    ]
    scope = {"type": "http", "method": "GET", "path": "/gradio_api/file=/x", "headers": headers}

    async def nothing(*_):
        return {}

    async def per_call(app):
        t0 = time.perf_counter()
        for _ in range(n):
            await app(scope, nothing, nothing)
        return (time.perf_counter() - t0) / n * 1e6

    guarded = RequestGuard(inner, allowed_names("127.0.0.1"))
    return asyncio.run(per_call(guarded)), asyncio.run(per_call(inner))


def cpu_seconds(pid: int) -> float:
    """CPU time (user + system) a process has used so far."""
    with open(f"/proc/{pid}/stat") as f:
        fields = f.read().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def accept_next(sv, views) -> None:
    vid = next(views)
    review.act(sv, vid, "accept", client="bench")
    review.view_page(sv, review.neighbour(sv, vid, 1, "to review"), 1, "slider")


def start_training(demo_db: str) -> subprocess.Popen:
    """The trainer as a train job starts it (niced child), on the demo export; returns once
    it is stepping."""
    from curator.runs import child_setup

    run = "/tmp/amos-bench-run"
    shutil.rmtree(run, ignore_errors=True)
    data = os.path.join(Workspace(demo_db).default_export(), FILES["train"])
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "trainer",
            "train",
            "--config",
            "demo-cpu",
            "--out",
            run,
            "--set",
            f"datasets={json.dumps([data])}",
            "--set",
            "test=[]",
            "--set",
            "epochs=50",
            "--set",
            "matching=[]",
        ],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.STDOUT,
        preexec_fn=child_setup,
    )
    t0 = time.time()
    while time.time() - t0 < 120:
        if (RunDir(run, create=False).read_status() or {}).get("step", 0) >= 2:
            return proc
        time.sleep(0.5)
    proc.terminate()
    raise RuntimeError("the trainer did not start stepping within 2 minutes")


def main(argv: list[str] | None = None) -> None:
    """`python -m bench.app [DEMO_STORE] [--quick] [--json OUT]`."""
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument(
        "demo_db",
        nargs="?",
        default=None,
        metavar="DEMO_STORE",
        help=f"demo store whose files the big store reuses (default {DEFAULT})",
    )
    bench_main(NAME, run, p, ("demo_db",), argv)


if __name__ == "__main__":
    main()
