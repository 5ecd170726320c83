"""The JSON records of the benchmarks (``--json PATH``, benchmarks/record.py): what one holds,
checked on a tiny run of bench_collect.py against the dataset it wrote, and on write_record
itself."""

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
import torch

import torchrl_simmetric
from torchrl_simmetric.utils import cpu_description

ROOT = Path(__file__).resolve().parents[1]
KEYS = {"benchmark", "command", "date", "version", "torch", "cpu", "threads", "figures"}


@pytest.mark.slow  # a subprocess that collects a dataset
def test_bench_collect_record_holds_the_figures_of_the_dataset_it_wrote(tmp_path):
    subprocess.run(
        [
            sys.executable,
            "benchmarks/bench_collect.py",
            "--num-transitions",
            "2000",
            "--out",
            str(tmp_path / "ds"),
            "--json",
            str(tmp_path / "r.json"),
        ],
        cwd=ROOT,
        env={**os.environ, "OMP_NUM_THREADS": "1"},
        capture_output=True,
        text=True,
        check=True,
    )
    record = json.loads((tmp_path / "r.json").read_text())
    meta = json.loads((tmp_path / "ds" / "meta.json").read_text())
    assert set(record) == KEYS
    assert record["benchmark"] == "bench_collect"
    assert record["command"] == f"python benchmarks/bench_collect.py --num-transitions 2000 --out {tmp_path / 'ds'}"
    assert "--json" not in record["command"]
    assert record["version"] == torchrl_simmetric.__version__ and record["torch"] == torch.__version__
    assert record["cpu"] == cpu_description() and record["threads"] == 1
    figures = record["figures"]
    assert figures["args"] == {"num_transitions": 2000, "out": str(tmp_path / "ds")}
    assert figures["transitions"] == meta["num_transitions"] == 2000
    assert figures["episodes"] == meta["num_episodes"]
    assert figures["bytes_on_disk"] == meta["bytes_on_disk"]
    assert figures["bytes_per_transition"] == meta["bytes_on_disk"] / meta["num_transitions"]
    assert figures["transitions_per_s"] == figures["transitions"] / figures["collection_s"] > 0


def test_write_record_drops_the_json_option_and_writes_whole_json(tmp_path, monkeypatch):
    monkeypatch.syspath_prepend(str(ROOT / "benchmarks"))
    from record import write_record

    path = tmp_path / "sub" / "r.json"
    argv = ["benchmarks/bench_x.py", "--steps", "3", "--json", str(path), "--name=a b", "--json=other.json"]
    write_record(path, {"rate": 1.5, "table": {"fp32": {"steps_per_s": 2}}}, argv=argv)
    record = json.loads(path.read_text())
    assert set(record) == KEYS
    assert record["benchmark"] == "bench_x"
    assert record["command"] == "python benchmarks/bench_x.py --steps 3 '--name=a b'"
    assert record["figures"] == {"rate": 1.5, "table": {"fp32": {"steps_per_s": 2}}}
    assert record["date"].endswith("+00:00") and len(record["date"]) == len("2026-01-01T00:00:00+00:00")
    assert not [p for p in path.parent.iterdir() if p != path]  # no temporary file left beside it
