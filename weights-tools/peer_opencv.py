#!/usr/bin/env python3
"""OpenCV peer check of scc-loc's CPU geometry.

Runs cv2.solvePnPRansac (USAC_MAGSAC, the authors' settings: 8 px, 1000 iterations, 0.999)
and cv2.findHomography (USAC_MAGSAC, 3 px, 2000 iterations, 0.999: the authors' matcher
pre-filter) on the synthetic data written by `cargo run --release --example geometry_dump --
OUT.json`, and prints accuracy and speed beside scc-loc's numbers stored in the same file.

    pip install opencv-python-headless numpy
    python3 weights-tools/peer_opencv.py OUT.json [--threads N]
"""
import argparse
import json
import time

import cv2
import numpy as np


def median_ms(fn, repeats):
    """Median thread CPU time (ms) over `repeats` calls: the cores are shared, so wall time
    would measure the other processes; the Rust side measures the same way."""
    t = []
    for _ in range(repeats):
        s = time.thread_time_ns()
        fn()
        t.append((time.thread_time_ns() - s) * 1e-6)
    return float(np.median(t))


def pr(mask, truth):
    """(precision, recall) of an inlier mask against the true inliers."""
    mask = np.asarray(mask, bool)
    truth = np.asarray(truth, bool)
    tp = np.sum(mask & truth)
    return tp / max(mask.sum(), 1), tp / max(truth.sum(), 1)


def transfer_err(h_est, h_true):
    """Mean transfer error (px) of h_est against h_true over a 9x9 grid on 640x512."""
    g = np.array([[x, y, 1.0] for y in np.linspace(0, 512, 9) for x in np.linspace(0, 640, 9)]).T
    a = h_est @ g
    b = h_true @ g
    a = a[:2] / a[2]
    b = b[:2] / b[2]
    return float(np.mean(np.linalg.norm(a - b, axis=0)))


def summarize(rows):
    a = np.array(rows, float)
    return np.median(a, axis=0) if len(a) else np.full(4, np.nan)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("data")
    ap.add_argument("--threads", type=int, default=1, help="cv2.setNumThreads (ours is single-threaded)")
    args = ap.parse_args()
    cv2.setNumThreads(args.threads)
    cv2.setRNGSeed(0)
    doc = json.load(open(args.data))
    reps = doc["repeats"]
    print(f"OpenCV {cv2.__version__}, {args.threads} thread(s); medians over scenes; ms = thread CPU time, median of {reps} runs")

    print("\n## PnP (500 correspondences, 1 px noise): centre error m | inlier precision | recall | ms")
    by_ratio = {}
    for s in doc["pnp"]:
        K = np.array(s["K"], float)
        obj = np.array(s["world"], float)
        img = np.array(s["image"], float)
        truth = np.array(s["is_inlier"], bool)
        c_true = np.array(s["true_centre"])

        def run():
            return cv2.solvePnPRansac(obj, img, K, None, flags=cv2.USAC_MAGSAC, reprojectionError=8.0,
                                      iterationsCount=1000, confidence=0.999)

        ok, rvec, tvec, inl = run()
        ms = median_ms(run, reps)
        row = by_ratio.setdefault(s["outlier_ratio"], {"opencv": [], "ours_plain": [], "ours_constrained": [], "fail": {}})
        if ok and inl is not None:
            R, _ = cv2.Rodrigues(rvec)
            c = (-R.T @ tvec).ravel()
            mask = np.zeros(len(obj), bool)
            mask[inl.ravel()] = True
            p, r = pr(mask, truth)
            row["opencv"].append([np.linalg.norm(c - c_true), p, r, ms])
        else:
            row["fail"]["opencv"] = row["fail"].get("opencv", 0) + 1
        for name in ("ours_plain", "ours_constrained"):
            o = s["ours"][name]
            if "centre" in o:
                p, r = pr(o["inliers"], truth)
                row[name].append([np.linalg.norm(np.array(o["centre"]) - c_true), p, r, o["ms"]])
            else:
                row["fail"][name] = row["fail"].get(name, 0) + 1
    print(f"{'outliers':>8} | {'method':<17} | {'err m':>7} | {'prec':>5} | {'rec':>5} | {'ms':>7} | fails")
    for ratio in sorted(by_ratio):
        row = by_ratio[ratio]
        for name in ("opencv", "ours_plain", "ours_constrained"):
            e, p, r, ms = summarize(row[name])
            print(f"{ratio:>8.1f} | {name:<17} | {e:7.3f} | {p:5.3f} | {r:5.3f} | {ms:7.2f} | {row['fail'].get(name, 0)}")

    print("\n## Homography (1 px noise): mean transfer error px | inlier precision | recall | ms")
    groups = {}
    for s in doc["homography"]:
        src = np.array(s["src"], np.float64)
        dst = np.array(s["dst"], np.float64)
        truth = np.array(s["is_inlier"], bool)
        h_true = np.array(s["true_H"], float)

        def run():
            return cv2.findHomography(src, dst, cv2.USAC_MAGSAC, 3.0, maxIters=2000, confidence=0.999)

        H, mask = run()
        ms = median_ms(run, reps)
        g = groups.setdefault((s["n"], s["outlier_ratio"]), {"opencv": [], "ours": []})
        if H is not None:
            p, r = pr(mask.ravel().astype(bool), truth)
            g["opencv"].append([transfer_err(H, h_true), p, r, ms])
        o = s["ours"]
        if "H" in o:
            p, r = pr(o["inliers"], truth)
            g["ours"].append([transfer_err(np.array(o["H"]), h_true), p, r, o["ms"]])
    print(f"{'n':>5} | {'outliers':>8} | {'method':<6} | {'err px':>7} | {'prec':>5} | {'rec':>5} | {'ms':>7}")
    for key in sorted(groups):
        for name in ("opencv", "ours"):
            e, p, r, ms = summarize(groups[key][name])
            print(f"{key[0]:>5} | {key[1]:>8.1f} | {name:<6} | {e:7.3f} | {p:5.3f} | {r:5.3f} | {ms:7.2f}")


    if "candidate" in doc:
        print("\n## scc-loc, one whole candidate (3000 matches in, 5 % decoys, 1 px noise): median CPU ms per stage")
        stages = ["prefilter", "grid", "texture", "topology", "consistency", "postfilter", "lift", "pose", "total"]
        print(f"{'outliers':>8} | " + " | ".join(f"{s:>11}" for s in stages) + " | counts (in, pre, grid, tex, topo, cons, post) | err m")
        by = {}
        for c in doc["candidate"]:
            by.setdefault(c["outlier_ratio"], []).append(c)
        for ratio in sorted(by):
            rows = by[ratio]
            ms = [np.median([r["ms"][s] for r in rows]) for s in stages]
            counts = np.median(np.array([r["counts"] for r in rows]), axis=0).astype(int).tolist()
            errs = [r["centre_error_m"] for r in rows if r["centre_error_m"] is not None]
            fails = len(rows) - len(errs)
            err = np.median(errs) if errs else float("nan")
            print(f"{ratio:>8.1f} | " + " | ".join(f"{v:11.2f}" for v in ms) + f" | {counts} | {err:.3f}" + (f" ({fails} failed)" if fails else ""))


if __name__ == "__main__":
    main()
