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


def test_psi_plateau_finds_the_first_window_past_each_threshold(tmp_path, monkeypatch):
    """benchmarks/psi_plateau.py on a run folder written here: the first logged step above 0.3
    and the first at or above 0.97, null where a run never got there; a dotted folder name is
    refused (a docs key splits on dots)."""
    monkeypatch.syspath_prepend(str(ROOT / "benchmarks"))
    from psi_plateau import ACCURACY_CSV, main, plateau

    def run_folder(name, curve):
        run = tmp_path / name
        (run / ACCURACY_CSV).parent.mkdir(parents=True)
        (run / ACCURACY_CSV).write_text("".join(f"{step},{acc}\n" for step, acc in curve))
        (run / "config.yaml").write_text(
            "seed: 3\nenv: {grid_size: 10}\nencoder: {init: torch}\nsingle_step: {lr: 0.0002, head_inputs: pair}\n"
        )
        return run

    learnt = plateau(
        run_folder("learnt", [(50, 0.25), (100, 0.3), (150, 0.31), (200, 0.969), (250, 0.97), (300, 0.98)])
    )
    assert (learnt["left_chance"], learnt["reached"], learnt["steps"], learnt["final_accuracy"]) == (
        150,
        250,
        300,
        0.98,
    )
    assert (learnt["lr"], learnt["head_inputs"], learnt["seed"], learnt["grid_size"]) == (0.0002, "pair", 3, 10)
    assert learnt["encoder"]["init"] == "torch"
    stuck = plateau(run_folder("stuck", [(50, 0.25), (100, 0.27)]))
    assert stuck["left_chance"] is None and stuck["reached"] is None and stuck["steps"] == 100
    with pytest.raises(SystemExit):
        main([str(run_folder("v0.3", [(50, 0.5)]))])
