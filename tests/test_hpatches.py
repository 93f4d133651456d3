"""HPatches' verification and retrieval tasks (`trainer.hpatches`): the benchmark's AP and
AUC on hand-computed cases, its protocol on a tiny release with task files written here, and
task files that are not what they claim."""

import os
import subprocess
import sys

import cv2
import numpy as np
import pytest

from pipeline.patchsets.file import PatchFileError
from tests.conftest import REPO
from trainer.evaluate import sift_describe
from trainer.hpatches import average_precision, retrieval, roc_auc, verification

N_PATCHES = 8


def write_release(root, rng, unrelated_tough=True):
    """Two sequences of 8 patches; easy, hard, tough = more and more noise; the tough images
    of `v_b` unrelated to its reference."""
    for seq in ("i_a", "v_b"):
        os.makedirs(root / seq)
        ref = rng.integers(0, 255, (N_PATCHES * 65, 65), dtype=np.uint8)
        cv2.imwrite(str(root / seq / "ref.png"), ref)
        for level, noise in (("e", 2), ("h", 20), ("t", 60)):
            for k in range(1, 6):
                img = np.clip(ref + rng.normal(0, noise, ref.shape), 0, 255).astype(np.uint8)
                if unrelated_tough and seq == "v_b" and level == "t":
                    img = rng.integers(0, 255, ref.shape, dtype=np.uint8)
                cv2.imwrite(str(root / seq / f"{level}{k}.png"), img)


def write_tasks(folder, rng, n=40, split="a"):
    """Verification pairs (as many negatives of each kind as positives) and a retrieval pool,
    in hpatches-benchmark's layout."""
    os.makedirs(folder, exist_ok=True)
    seqs = ("i_a", "v_b")
    pos, intra, inter = [], [], []
    for _ in range(n):
        s = seqs[rng.integers(2)]
        t1, t2 = rng.choice(6, 2, replace=False)
        i, j = rng.choice(N_PATCHES, 2, replace=False)
        pos.append((s, t1, i, s, t2, i))
        intra.append((s, t1, i, s, t2, j))
        inter.append((s, t1, i, seqs[seqs.index(s) - 1], t2, rng.integers(N_PATCHES)))
    header = "s1,t1,idx1,s2,t2,idx2\n"
    for name, rows in (("pos", pos), ("neg_intra", intra), ("neg_inter", inter)):
        with open(os.path.join(folder, f"verif_{name}_split-{split}.csv"), "w") as f:
            f.write(header + "".join(",".join(map(str, r)) + "\n" for r in rows))
    with open(os.path.join(folder, f"retr_queries_split-{split}.csv"), "w") as f:
        f.write("s,idx\n" + "".join(f"{s},{i}\n" for s in seqs for i in (0, 3)))
    with open(os.path.join(folder, f"retr_distractors_split-{split}.csv"), "w") as f:
        f.write("s,idx\n" + "".join(f"{s},{i}\n" for s in seqs for i in range(N_PATCHES)))


def test_ap_and_auc_as_the_benchmark_computes_them():
    scores, labels = np.array([3.0, 2.0, 1.0]), np.array([1, 0, 1])
    # recall 0, .5, .5, 1 at precision 1, 1, .5, 2/3: trapezoids .5 + 0 + .5 (.5 + 2/3) / 2
    assert average_precision(scores, labels) == pytest.approx(0.5 + 0.5 * (0.5 + 2 / 3) / 2)
    assert roc_auc(scores, labels) == pytest.approx(0.5)
    # a tie keeps the input order: the negative first, so precision 0 at recall 0 then .5 at 1
    assert average_precision(np.array([1.0, 1.0]), np.array([0, 1])) == pytest.approx(0.25)
    assert roc_auc(np.array([2.0, 1.0]), np.array([1, 0])) == pytest.approx(1.0)


def test_verification_and_retrieval_on_a_tiny_release(tmp_path):
    rng = np.random.default_rng(0)
    write_release(tmp_path / "hp", rng)
    write_tasks(str(tmp_path / "tasks"), rng)
    v = verification(str(tmp_path / "hp"), str(tmp_path / "tasks"), sift_describe)
    for kind in ("intra", "inter"):
        assert v[f"verif_{kind}_imbalanced_e"] > 0.95 and v[f"verif_{kind}_balanced_e"] > 0.95
        assert v[f"verif_{kind}_balanced_t"] < v[f"verif_{kind}_balanced_e"]
    for balance in ("balanced", "imbalanced"):
        parts = [v[f"verif_{k}_{balance}_{lv}"] for k in ("intra", "inter") for lv in "eht"]
        assert v[f"verif_{balance}"] == pytest.approx(np.mean(parts))
    r = retrieval(str(tmp_path / "hp"), str(tmp_path / "tasks"), sift_describe)
    assert r["retr_e"] > 0.95 and r["retr_t"] < r["retr_e"]
    # 5 positives + 8 distractors of the other sequence: every pool size takes them all
    assert r["retr_e@100"] == r["retr_e@20000"] == r["retr_e"]
    assert r["retr"] == pytest.approx(np.mean([r[f"retr_{lv}"] for lv in "eht"]))


def test_task_files_that_are_not_what_they_claim(tmp_path):
    rng = np.random.default_rng(1)
    write_release(tmp_path / "hp", rng)
    tasks = tmp_path / "tasks"
    write_tasks(str(tasks), rng)
    hp = str(tmp_path / "hp")

    def expect(kind, match):
        with pytest.raises(kind, match=match):
            verification(hp, str(tasks), sift_describe)

    pos = tasks / "verif_pos_split-a.csv"
    good = pos.read_text()
    pos.write_text(good + good.splitlines()[1] + "\n")  # one positive more than negatives
    expect(PatchFileError, "as many negatives")
    pos.write_text("a,b\n1,2\n")
    expect(PatchFileError, "header")
    pos.write_text(good.replace("i_a,", "i_zz,", 1))
    expect(FileNotFoundError, "lacks")
    pos.write_text(good.replace("i_a,", "../i_a,", 1))
    expect(PatchFileError, "not a sequence name")
    first = good.splitlines()[1].split(",")
    pos.write_text(good.replace(",".join(first), ",".join([*first[:2], "999", *first[3:]]), 1))
    expect(PatchFileError, "no patch 999")
    pos.write_text(good.replace(",".join(first), ",".join([first[0], "7", *first[2:]]), 1))
    expect(PatchFileError, "0-5")
    os.remove(tasks / "verif_neg_inter_split-a.csv")
    expect(FileNotFoundError, "task file")


def test_evaluate_cli_adds_verification_and_retrieval(tmp_path):
    rng = np.random.default_rng(2)
    write_release(tmp_path / "hp", rng)
    write_tasks(str(tmp_path / "tasks"), rng, n=20)
    args = [sys.executable, "-m", "trainer", "evaluate", "--hpatches", str(tmp_path / "hp")]
    r = subprocess.run(
        [*args, "--hpatches-tasks", str(tmp_path / "tasks"), "--json", str(tmp_path / "r.json")],
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert r.returncode == 0, r.stderr
    assert "verif_imbalanced" in r.stdout and "retr" in r.stdout
    bad = subprocess.run(
        [sys.executable, "-m", "trainer", "evaluate", "--hpatches-tasks", str(tmp_path)],
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert bad.returncode == 2 and "needs --hpatches" in bad.stderr
