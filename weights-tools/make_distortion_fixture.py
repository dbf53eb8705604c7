"""Writes tests/fixtures/distortion_opencv.json: OpenCV's Brown-Conrady model on a few
calibrations, for tests/field.rs (scc_loc::geo::camera::Distortion against cv2).

For each camera (K, distCoeffs = k1, k2, p1, p2, k3) and a grid of ideal pixels over a 640 x 512
frame: `observed` = cv2.projectPoints of the ray through each ideal pixel (the distortion), and
`undistorted` = cv2.undistortPoints(observed, K, D, P=K) run to convergence (COUNT + EPS,
200 iterations, 1e-12 px) — the inverse the pipeline applies to matches before PnP.

Usage: python3 weights-tools/make_distortion_fixture.py [OUT.json]
"""
import json
import sys

import cv2
import numpy as np

W, H = 640, 512
CAMERAS = [
    # Mild barrel distortion of a thermal core lens, principal point off centre.
    dict(fx=800.0, fy=795.0, cx=322.5, cy=251.0, d=[-0.12, 0.05, 0.001, -0.0015, -0.01]),
    # Pincushion with stronger tangential terms.
    dict(fx=1200.0, fy=1210.0, cx=310.0, cy=262.0, d=[0.08, -0.2, -0.002, 0.003, 0.15]),
    # Wide angle, strong barrel.
    dict(fx=420.0, fy=420.0, cx=320.0, cy=256.0, d=[-0.28, 0.09, 0.0005, 0.0002, -0.012]),
]


def main():
    out = sys.argv[1] if len(sys.argv) > 1 else "tests/fixtures/distortion_opencv.json"
    xs, ys = np.meshgrid(np.linspace(0.0, W, 9), np.linspace(0.0, H, 7))
    ideal = np.stack([xs.ravel(), ys.ravel()], axis=1)
    cams = []
    for c in CAMERAS:
        K = np.array([[c["fx"], 0, c["cx"]], [0, c["fy"], c["cy"]], [0, 0, 1]], dtype=np.float64)
        D = np.array(c["d"], dtype=np.float64)
        rays = np.stack([(ideal[:, 0] - c["cx"]) / c["fx"], (ideal[:, 1] - c["cy"]) / c["fy"], np.ones(len(ideal))], axis=1)
        observed, _ = cv2.projectPoints(rays.reshape(-1, 1, 3), np.zeros(3), np.zeros(3), K, D)
        observed = observed.reshape(-1, 2)
        crit = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 200, 1e-12)
        und = cv2.undistortPoints(observed.reshape(-1, 1, 2), K, D, None, K, criteria=crit).reshape(-1, 2)
        cams.append(dict(fx=c["fx"], fy=c["fy"], cx=c["cx"], cy=c["cy"], dist=c["d"], ideal=ideal.tolist(), observed=observed.tolist(), undistorted=und.tolist()))
    with open(out, "w") as f:
        json.dump(dict(generator="weights-tools/make_distortion_fixture.py", opencv=cv2.__version__, width=W, height=H, cameras=cams), f)
        f.write("\n")
    print(f"wrote {out}: {len(cams)} cameras x {len(ideal)} points (OpenCV {cv2.__version__})")


if __name__ == "__main__":
    main()
