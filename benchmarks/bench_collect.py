"""Expert-dataset collection: transitions/s, bytes per stored transition, peak RSS.

    python benchmarks/bench_collect.py [--num-transitions 1000000] [--out DIR] [--json PATH]

The collection runs in a fresh child process so that its peak resident memory is its own.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from record import add_json_option, run_args, write_record

CHILD = """
import sys, time, json, resource
from torchrl_simmetric.data import CollectionSettings, collect_dataset, load_dataset_meta
start = time.perf_counter()
collect_dataset(sys.argv[1], CollectionSettings(num_transitions=int(sys.argv[2])), overwrite=True, progress=False)
wall = time.perf_counter() - start
meta = load_dataset_meta(sys.argv[1])
print(json.dumps({"wall_s": wall, "meta": meta,
                  "peak_rss_kb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss}))
"""


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--num-transitions", type=int, default=1_000_000)
    parser.add_argument("--out", default=None, help="dataset folder (default: a temporary one)")
    add_json_option(parser)
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(args.out) if args.out else Path(tmp) / "nav2d"
        start = time.perf_counter()
        proc = subprocess.run(
            [sys.executable, "-c", CHILD, str(out), str(args.num_transitions)],
            capture_output=True,
            text=True,
            check=True,
        )
        process_wall = time.perf_counter() - start
        result = json.loads(proc.stdout.strip().splitlines()[-1])
        meta = result["meta"]
        n = meta["num_transitions"]
        print(f"transitions           : {n:,} ({meta['num_episodes']:,} episodes)")
        print(f"collection time       : {result['wall_s']:.1f} s  ({n / result['wall_s']:,.0f} transitions/s)")
        print(f"process time          : {process_wall:.1f} s  (with interpreter start and imports)")
        print(f"bytes on disk         : {meta['bytes_on_disk']:,}  ({meta['bytes_on_disk'] / n:.1f} bytes/transition)")
        print(f"peak RSS (collector)  : {result['peak_rss_kb'] / 1024:,.0f} MiB")
    figures = {
        "args": run_args(args),
        "transitions": n,
        "episodes": meta["num_episodes"],
        "collection_s": result["wall_s"],
        "transitions_per_s": n / result["wall_s"],
        "process_s": process_wall,
        "bytes_on_disk": meta["bytes_on_disk"],
        "bytes_per_transition": meta["bytes_on_disk"] / n,
        "peak_rss_mib": result["peak_rss_kb"] / 1024,
    }
    if args.json:
        write_record(args.json, figures)


if __name__ == "__main__":
    main()
