"""The JSON record a benchmark writes with ``--json PATH``: the figures it printed, the command
that printed them, when, and on what (library and torch versions, CPU, threads).

    from record import add_json_option, write_record
    add_json_option(parser)  # --json PATH
    ...
    if args.json:
        write_record(args.json, figures)
"""

from __future__ import annotations

import datetime
import shlex
import sys
from pathlib import Path

import torch

import torchrl_simmetric
from torchrl_simmetric.utils import atomic_write_json, cpu_description


def add_json_option(parser) -> None:
    """Give an ``argparse`` parser the ``--json PATH`` option every benchmark takes."""
    parser.add_argument(
        "--json", metavar="PATH", help="also write the printed figures to PATH as a JSON record (benchmarks/record.py)"
    )


def run_args(args) -> dict:
    """The parsed arguments that size a run (``vars(args)`` less ``json``), for its figures."""
    return {k: v for k, v in vars(args).items() if k != "json"}


def _command(argv: list[str]) -> str:
    """``python benchmarks/<script>.py`` and the arguments of ``argv``, less ``--json PATH``."""
    args, rest = [], iter(argv[1:])
    for arg in rest:
        if arg == "--json":
            next(rest, None)
        elif not arg.startswith("--json="):
            args.append(arg)
    return shlex.join(["python", f"benchmarks/{Path(argv[0]).name}", *args])


def write_record(path, figures: dict, *, argv=None) -> None:
    """Write ``figures`` to ``path`` (atomically) as a record of this run; ``argv`` defaults
    to ``sys.argv``, whose first item names the benchmark."""
    argv = list(sys.argv if argv is None else argv)
    atomic_write_json(
        path,
        {
            "benchmark": Path(argv[0]).stem,
            "command": _command(argv),
            "date": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
            "version": torchrl_simmetric.__version__,
            "torch": torch.__version__,
            "cpu": cpu_description(),
            "threads": torch.get_num_threads(),
            "figures": figures,
        },
    )
