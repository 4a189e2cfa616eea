"""Campaign throughput: the quickstart wall time, tasks per second at the column and FEM
levels with one and two workers, and the dispatch overhead.

    python benchmarks/bench_campaign.py [--tasks N]

Overhead = campaign wall time (plan, cluster start, warm-up, tasks, collect, shutdown)
against the ideal sum(task times) / workers; "steady" leaves out the start-up (time from
the client being up to the last result). The machine is shared: repeat to see the noise.
"""

from __future__ import annotations

import argparse
import shutil
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "tests"))

CAMP = """
name = "{name}"
components = ["MCC", "DCPD", "STA"]
library = ["library/*.nc"]
[targets]
design = "lattice"
m = {m}
[stages]
to_density = [0.7, 0.8]
[scene]
model = "{model}"
{mesh}
[output]
run_dir = "runs/{name}"
"""


def run_one(folder, name, text, workers):
    from screening.campaign import load_campaign, run_campaign

    path = folder / f"{name}.toml"
    path.write_text(text)
    marks = {}
    t0 = time.perf_counter()
    s = run_campaign(load_campaign(path), workers=workers,
                     on_start=lambda c, n: marks.setdefault("up", time.perf_counter()),
                     progress=lambda d, t: marks.__setitem__("last", time.perf_counter()))
    wall = time.perf_counter() - t0
    steady = marks.get("last", t0) - marks.get("up", t0)
    ideal = s.task_seconds / max(1, s.workers)
    return s, wall, steady, ideal


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--m", type=int, default=6, help="lattice steps (m=6: 28 tasks)")
    args = ap.parse_args()
    from test_campaign_lib import make_library

    folder = Path(tempfile.mkdtemp(prefix="bench-campaign-"))
    try:
        make_library(folder / "library")
        shutil.copy(ROOT / "campaigns" / "quickstart.toml", folder / "quickstart.toml")
        from screening.campaign import load_campaign, run_campaign

        t0 = time.perf_counter()
        s = run_campaign(load_campaign(folder / "quickstart.toml"))
        print(f"quickstart: {s.total} tasks, {s.failed} failed, wall {time.perf_counter() - t0:.1f}"
              f" s on {s.workers} workers (sum of task times {s.task_seconds:.1f} s)")
        print(f"\n{'level':<12}{'workers':>8}{'tasks':>7}{'wall s':>9}{'steady s':>10}"
              f"{'tasks/s':>9}{'ideal s':>9}{'overhead':>10}")
        for model, mesh in (("column", ""), ("fem", 'mesh = "coarse"'),
                            ("fem", 'mesh = "standard"')):
            for w in (1, 2):
                name = f"{model}-{mesh.split('=')[-1].strip(' ' + chr(34)) or 'x'}-{w}"
                s, wall, steady, ideal = run_one(folder, name, CAMP.format(
                    name=name, m=args.m, model=model, mesh=mesh), w)
                lvl = model + (f" {mesh.split('=')[-1].strip(' ' + chr(34))}" if mesh else "")
                print(f"{lvl:<12}{w:>8}{s.total:>7}{wall:>9.1f}{steady:>10.1f}"
                      f"{s.total / max(steady, 1e-9):>9.2f}{ideal:>9.1f}"
                      f"{wall / max(ideal, 1e-9):>9.1f}x", flush=True)
    finally:
        shutil.rmtree(folder, ignore_errors=True)


if __name__ == "__main__":
    main()
