"""Rebuild docs/view_figure.png: what `doraemon view` shows, rendered from a log's own data.

Example:

    .venv/bin/python docs/make_view_figure.py demo-output/logs/house3_ep002_*.mcap

A screenshot of Rerun's native viewer could not be taken on the build machine
(no GPU; under Xvfb the viewer ran on llvmpipe Vulkan but the captured screen
stayed black, and the GL backend lacks the R32Float format Rerun needs), so
this figure draws the same data: the camera frame with the candidate arrows
(the chosen one green), depth, and the top-down trajectory.
"""

from __future__ import annotations

import sys
from pathlib import Path

import cv2
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from doraemon_replay.log.reader import EpisodeLog


def main(path: str, step: int = 15) -> None:
    with EpisodeLog(path) as log:
        record, obs = next((r, o) for r, o in log.frames() if r["step"] == step)
        house = log.metadata.get("house")
    img = obs.rgb[..., ::-1].copy()
    h, w = img.shape[:2]
    for c in record["candidates"]:
        if not c.get("endpoint_px"):
            continue
        end = (int(c["endpoint_px"][0]), int(c["endpoint_px"][1]))
        color = (60, 220, 40) if c["id"] == record["chosen"] else (40, 40, 230)
        cv2.arrowedLine(img, (w // 2, h - 1), end, color, 3 if c["id"] == record["chosen"] else 2)
        cv2.putText(img, str(c["id"]), (end[0] + 6, end[1]), cv2.FONT_HERSHEY_SIMPLEX, 0.7,
                    color, 2)
    depth = cv2.applyColorMap((np.clip(obs.depth / 5.0, 0, 1) * 255).astype(np.uint8),
                              cv2.COLORMAP_VIRIDIS)
    top = np.hstack([img, depth])
    from evaluators import plots
    from evaluators.logs import evaluate_row

    row, res, meta = evaluate_row(path)
    out = Path(__file__).resolve().parent
    traj = plots.trajectory(out, Path(path).name, {**res, "success": row["success"]}, house,
                            meta["goal_ids"])
    t = cv2.imread(str(traj))
    traj.unlink()  # only the composite is kept
    t = cv2.resize(t, (int(t.shape[1] * top.shape[0] * 1.2 / t.shape[0]), int(top.shape[0] * 1.2)))
    canvas = np.full((top.shape[0] + t.shape[0], max(top.shape[1], t.shape[1]), 3), 255, np.uint8)
    canvas[: top.shape[0], : top.shape[1]] = top
    canvas[top.shape[0]:, : t.shape[1]] = t
    canvas = cv2.resize(canvas, (canvas.shape[1] // 2, canvas.shape[0] // 2),
                        interpolation=cv2.INTER_AREA)
    cv2.imwrite(str(out / "view_figure.png"), canvas)


if __name__ == "__main__":
    main(sys.argv[1])
