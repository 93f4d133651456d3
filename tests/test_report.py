"""`report` without truth: what a real archive's store holds, as text, JSON and HTML."""

import json

from curator.decisions import decide
from curator.store import Store
from tests.conftest import copy_store, run_cli


def test_report_without_truth_summarises_the_store(exported, tmp_path):
    store = copy_store(exported[0], str(tmp_path / "s.db"))
    view = store.usable_views()[0]
    decide(store, view.id, "reject", "misregistered", client="ann")
    r = run_cli("report", "--db", store.path, "--html", tmp_path / "r.html")
    assert r.returncode == 0, r.stderr
    for line in (
        "files:",
        "cameras:",
        "rejected by reason:",
        "views:",
        "registration:",
        "ECC correlation (intensity):",
        "review:",
        "export ",
        "html report:",
    ):
        assert line in r.stdout, line
    s = json.loads(run_cli("report", "--db", store.path, "--json").stdout)["summary"]
    counts = Store(store.path).counts()
    assert s["files"]["images"] == counts["images"] > s["files"]["unreadable"] > 0
    cams = s["cameras"]
    assert cams["kept"] + cams["rejected"] == cams["total"]
    assert sum(cams["rejected_by_reason"].values()) >= cams["rejected"]
    reg = s["registration"]
    assert reg["members"]["ok"] > 0 and 0.7 <= reg["ecc_rho"]["p5"] <= reg["ecc_rho"]["p95"] <= 1
    assert reg["on_edges"] == reg["structure_rho"]["n"] > 0  # night frames, on edges
    assert s["review"]["views"]["rejected"] == 1
    assert s["review"]["decisions_by_reviewer"] == {"ann": 1}
    assert s["exports"][0]["test_views"] == 1 and s["exports"][0]["train_sets"] > 0
    page = (tmp_path / "r.html").read_text()
    assert page.count("data:image/png;base64,") == 2 and "rejected by reason" in page
