"""Global image descriptors and appearance clustering (thesis: "Appearance clustering by K-means").

The thesis used AlexNet fc6; no weights may be downloaded here, so the default descriptor is
classical and costs ~1-2 ms per image on a 128-px copy:
- a tiny colour image (8x6 pixels, Lab): the overall layout of light and colour;
- a colour histogram (HSV, 8x4x4 bins): illumination colour, weather, season;
- GIST-like Gabor energy (3 scales x 6 orientations on a 64-px gray copy, pooled on a 4x4
  grid): texture and structure, which separates viewpoints and sharp from foggy frames.
Each block is L2-normalised and weighted so that no block dominates; the whole vector is L2
normalised. Any callable `gray/colour images -> (n, d) array` can replace it (see
`trainer.global_model` for a TorchScript model loaded from a local file).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import cv2
import numpy as np
from sklearn.cluster import KMeans, MiniBatchKMeans

from pipeline.config import setting


@dataclass(frozen=True)
class AppearanceConfig:
    """Settings of appearance clustering."""

    k: int = setting(120, lo=1, about="clusters per camera (thesis: K = 120)")
    size: int = setting(128, lo=16, about="descriptors are computed on a copy with this long side")
    minibatch_above: int = setting(
        5000, about="cameras with more images use MiniBatchKMeans (much faster)"
    )
    seed: int = setting(0, about="K-means initialisation seed")


@lru_cache(maxsize=1)
def _gabor_bank() -> list[np.ndarray]:
    bank = []
    for scale in (2.0, 4.0, 8.0):
        for k in range(6):
            kern = cv2.getGaborKernel(
                (int(4 * scale) | 1,) * 2,
                sigma=0.56 * scale,
                theta=np.pi * k / 6,
                lambd=scale,
                gamma=1.0,
                psi=0,
            )
            bank.append((kern - kern.mean()).astype(np.float32))
    return bank


def _unit(v: np.ndarray) -> np.ndarray:
    return v / (np.linalg.norm(v) + 1e-8)


def describe_image(bgr: np.ndarray, cfg: AppearanceConfig = AppearanceConfig()) -> np.ndarray:
    """Global descriptor of one BGR uint8 image, (d,) float32, L2-normalised."""
    h, w = bgr.shape[:2]
    scale = cfg.size / max(h, w)
    small = cv2.resize(
        bgr, (max(8, round(w * scale)), max(8, round(h * scale))), interpolation=cv2.INTER_AREA
    )
    lab = cv2.cvtColor(small, cv2.COLOR_BGR2LAB)
    tiny = cv2.resize(lab, (8, 6), interpolation=cv2.INTER_AREA).astype(np.float32).ravel()
    hsv = cv2.cvtColor(small, cv2.COLOR_BGR2HSV)
    hist = cv2.calcHist([hsv], [0, 1, 2], None, [8, 4, 4], [0, 180, 0, 256, 0, 256]).ravel()
    gray = cv2.cvtColor(small, cv2.COLOR_BGR2GRAY).astype(np.float32) / 255.0
    gray = cv2.resize(gray, (64, max(8, round(64 * h / w))), interpolation=cv2.INTER_AREA)
    energy = []
    for kern in _gabor_bank():
        resp = np.abs(cv2.filter2D(gray, cv2.CV_32F, kern))
        energy.append(cv2.resize(resp, (4, 4), interpolation=cv2.INTER_AREA).ravel())
    gist = np.concatenate(energy)
    return _unit(
        np.concatenate([_unit(tiny - tiny.mean()), 0.7 * _unit(np.sqrt(hist)), _unit(gist)])
    ).astype(np.float32)


def cluster_representatives(
    desc: np.ndarray, cfg: AppearanceConfig = AppearanceConfig()
) -> tuple[np.ndarray, list[int]]:
    """K-means on (n, d) descriptors: (cluster label per image, representative indices).

    The representative of a cluster is its image nearest to the centroid; two clusters cannot
    share one (the next nearest unused image is taken). With n <= K every image is its own
    cluster and representative.
    """
    n = len(desc)
    if n == 0:
        return np.zeros(0, int), []
    if n <= cfg.k:
        return np.arange(n), list(range(n))
    algo = MiniBatchKMeans if n > cfg.minibatch_above else KMeans
    km = algo(n_clusters=cfg.k, random_state=cfg.seed, n_init=3).fit(desc)
    dist = km.transform(desc)  # (n, k) distances to the centroids
    reps, used = [], set()
    for c in range(cfg.k):
        for i in np.argsort(dist[:, c]):
            if int(i) not in used:
                used.add(int(i))
                reps.append(int(i))
                break
    return km.labels_.astype(int), sorted(reps)
