#!/usr/bin/env python3
"""Peer for the segmentation benchmark: the same steps as `selfwire segment`
with scikit-image + skan (PyPI), for a side-by-side time and F1 comparison.

Steps: flat-field (large Gaussian background, divide) and denoise; somata by
threshold, opening, distance transform + watershed and size limits;
neurites by a multi-scale Hessian ridge filter (Sato), hysteresis,
skeletonisation and a skan graph of segments; connections as soma pairs
joined through that graph; stripes by an FFT peak of the masked image.

Usage: segment_peer.py IMAGE TRUTH.json [--um-per-px F]
Prints one JSON line: seconds (file read to results, imports excluded),
soma and connection F1 against the truth (Hungarian matching within 6 um).
Not used by the test suite.
"""
import json
import sys
import time
import warnings

warnings.filterwarnings("ignore")

import numpy as np
import scipy.ndimage as ndi
from scipy.optimize import linear_sum_assignment
from skimage import filters, io, measure, morphology, segmentation
from skimage.feature import peak_local_max
import skan


def f1(tp, nd, nt):
    return 1.0 if nd + nt == 0 else 2.0 * tp / (nd + nt)


def match(truth, det, max_d=6.0):
    if len(truth) == 0 or len(det) == 0:
        return 0, {}
    t = np.asarray(truth)[:, None, :]
    d = np.asarray(det)[None, :, :]
    cost = np.sqrt(((t - d) ** 2).sum(-1))
    big = cost > max_d
    c = np.where(big, 1e6, cost)
    r, k = linear_sum_assignment(c)
    ok = ~big[r, k]
    return int(ok.sum()), {int(kk): int(rr) for rr, kk in zip(r[ok], k[ok])}


def segment(path, um):
    img = io.imread(path).astype(np.float32)
    if img.ndim == 3:
        img = img[..., :3].mean(-1)
    img /= 65535.0 if img.max() > 255 else 255.0
    # Flat-field and denoise (phase/DHM: bright objects on grey).
    den = filters.gaussian(img, 0.8)
    bg = filters.gaussian(den, 30.0 / um)
    z = den / np.maximum(bg, 1e-4) - 1.0
    med = np.median(z)
    sd = 1.4826 * np.median(np.abs(z - med)) + 1e-9
    z = (z - med) / sd
    # Somata.
    r_min, r_max = 4.0 / um, 20.0 / um
    s = filters.gaussian(z, max(1.0, 0.25 * r_min))
    m = np.median(s)
    ssd = 1.4826 * np.median(np.abs(s - m)) + 1e-9
    lm = ndi.maximum_filter(s, footprint=morphology.disk(int(round(1.5 * r_min))))
    mask = (s > m + 3.5 * ssd) & (s >= 0.5 * (lm - m) + m)
    mask = morphology.binary_opening(mask, morphology.disk(int(np.ceil(0.75 * r_min))))
    dt = ndi.distance_transform_edt(mask)
    peaks = peak_local_max(dt, min_distance=max(1, int(r_min)), threshold_abs=0.5 * r_min, labels=measure.label(mask))
    markers = np.zeros(dt.shape, np.int32)
    markers[tuple(peaks.T)] = np.arange(1, len(peaks) + 1)
    labels = segmentation.watershed(-dt, markers, mask=mask)
    somata = []
    keep = np.zeros(labels.max() + 1, np.int32)
    for p in measure.regionprops(labels):
        if np.pi * r_min**2 <= p.area <= np.pi * r_max**2:
            somata.append(((p.centroid[1] + 0.5) * um, (p.centroid[0] + 0.5) * um))
            keep[p.label] = len(somata)
    labels = keep[labels]
    # Neurites.
    ridge = filters.sato(z, sigmas=[0.8 / um, 1.3 / um, 2.0 / um], black_ridges=False)
    ridge[ndi.binary_dilation(labels > 0)] = 0
    pos = ridge[ridge > 0]
    rm = np.median(pos) if pos.size else 0.0
    rs = 1.4826 * np.median(np.abs(pos - rm)) + 1e-9 if pos.size else 1.0
    nmask = filters.apply_hysteresis_threshold(ridge, rm + 2.0 * rs, rm + 8.0 * rs)
    nmask = morphology.remove_small_objects(nmask, int(30 / um))
    sk = morphology.skeletonize(nmask)
    sk = morphology.remove_small_objects(sk, int(15 / um), connectivity=2)
    # Graph and connections: skeleton branches whose ends touch somata
    # (labels grown by the attachment distance), joined through junctions.
    grown = segmentation.expand_labels(labels, distance=int(np.ceil(3.0 / um)) + 1)
    pairs = set()
    length_um = 0.0
    if sk.any():
        g = skan.Skeleton(sk)
        br = skan.summarize(g, separator="_")
        length_um = float(br["branch_distance"].sum()) * um
        coords = g.coordinates.astype(int)
        node_soma = {}
        adj = {}
        for a, b in zip(br["node_id_src"], br["node_id_dst"]):
            for n in (a, b):
                y, x = coords[n]
                lab = int(grown[y, x])
                if lab:
                    node_soma[n] = lab
            adj.setdefault(a, set()).add(b)
            adj.setdefault(b, set()).add(a)
        for start, lab in node_soma.items():
            seen, stack = {start}, [start]
            while stack:
                n = stack.pop()
                for nb in adj.get(n, ()):
                    if nb in seen:
                        continue
                    seen.add(nb)
                    other = node_soma.get(nb)
                    if other and other != lab:
                        pairs.add((min(lab, other), max(lab, other)))
                    elif not other:
                        stack.append(nb)
    # Stripes: FFT peak of the masked, windowed image (reported, not scored).
    flat = img / np.maximum(filters.gaussian(img, img.shape[0] / 4), 1e-4)
    flat = np.where(ndi.binary_dilation((labels > 0) | nmask, iterations=3), np.median(flat), flat)
    win = np.outer(np.hanning(flat.shape[0]), np.hanning(flat.shape[1]))
    spec = np.abs(np.fft.rfft2((flat - flat.mean()) * win)) ** 2
    spec[:3, :3] = 0
    peak = np.unravel_index(np.argmax(spec), spec.shape)
    return somata, sorted(pairs), length_um, peak


def main():
    args = sys.argv[1:]
    um = 1.0
    if "--um-per-px" in args:
        i = args.index("--um-per-px")
        um = float(args[i + 1])
        del args[i : i + 2]
    image, truth_path = args
    # Warm-up on a crop so one-off JIT compilation (skan uses numba) is not
    # charged to the peer.
    img = io.imread(image)
    io.imsave("/tmp/_peer_warmup.tif", img[:128, :128], check_contrast=False)
    segment("/tmp/_peer_warmup.tif", um)
    t0 = time.perf_counter()
    somata, pairs, length_um, _ = segment(image, um)
    seconds = time.perf_counter() - t0
    truth = json.load(open(truth_path))["culture"]
    ts = [(s["x_um"], s["y_um"]) for s in truth["somata"]]
    tid = {s["id"]: i for i, s in enumerate(truth["somata"])}
    tp, assign = match(ts, somata)
    tpairs = {tuple(sorted((tid[c["a"]], tid[c["b"]]))) for c in truth["observed"]["connections"]}
    dpairs = set()
    for a, b in pairs:
        if a - 1 in assign and b - 1 in assign:
            dpairs.add(tuple(sorted((assign[a - 1], assign[b - 1]))))
    ctp = len(dpairs & tpairs)
    print(json.dumps({
        "tool": "scikit-image+skan",
        "seconds": round(seconds, 4),
        "soma_f1": round(f1(tp, len(somata), len(ts)), 4),
        "connection_f1": round(f1(ctp, len(pairs), len(tpairs)), 4),
        "neurite_length_um": round(length_um, 1),
    }))


if __name__ == "__main__":
    main()
