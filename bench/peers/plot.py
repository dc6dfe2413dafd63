"""Frames/s against p99 per server, from the tables `bench/peers/run.py` prints (one log per condition).

.venv/bin/python bench/peers/plot.py quiet=peers.log "one core busy=peers_busy.log" --out docs/images/peers.png
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

LOAD = "closed c=16"


def rows(log: Path) -> list[dict[str, str]]:
    """The markdown table of a run.py log, one dict per row (values keep their ± spread)."""
    lines = [line for line in log.read_text().splitlines() if line.startswith("|")]
    if len(lines) < 3:
        raise SystemExit(f"{log}: no result table (was it run.py's output?)")
    head = [cell.strip() for cell in lines[0].strip("|").split("|")]
    return [dict(zip(head, (cell.strip() for cell in line.strip("|").split("|")), strict=True)) for line in lines[2:]]


def median(cell: str) -> float:
    return float(cell.split("±")[0])


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("logs", nargs="+", metavar="LABEL=LOG")
    parser.add_argument("--load", default=LOAD, help=f"which load row to plot (default {LOAD!r})")
    parser.add_argument("--frames", default="1280x960")
    parser.add_argument("--out", type=Path, required=True)
    args = parser.parse_args()

    import matplotlib

    matplotlib.use("Agg")  # files only: no display here
    import matplotlib.pyplot as plt

    figure, axes = plt.subplots(figsize=(7, 4.2), dpi=110)
    colours: dict[str, str] = {}
    for (label, log), marker in zip((item.split("=", 1) for item in args.logs), "os^D", strict=False):
        chosen = [r for r in rows(Path(log)) if r["load"] == args.load and r["frames"] == args.frames]
        for row in chosen:
            server = row["server"]
            colour = colours.setdefault(server, f"C{len(colours)}")
            x, y = median(row["p99 ms"]) / 1000, median(row["frames/s"])
            axes.scatter(x, y, marker=marker, s=50, color=colour, label=f"{server}, {label}")
    axes.legend(fontsize=7, ncol=2, loc="upper right")  # one entry per server and condition: no labels overlap
    axes.set_xlabel(f"p99 latency, s ({args.load}, {args.frames} JPEG)")
    axes.set_ylabel("frames/s")
    axes.set_title("Same model, runtime, threads and stages behind each server (up and left is better)", fontsize=9)
    axes.grid(alpha=0.3)
    figure.tight_layout()
    args.out.parent.mkdir(parents=True, exist_ok=True)
    figure.savefig(args.out)
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
