"""The configuration reference page (docs/configuration.md), generated from the one source of
every setting: each recipe's composed default config, and the comment beside the settings field
(or the schema entry) each key comes from. ``docs/make_tables.py`` writes and checks it."""

from __future__ import annotations

import inspect
import io
import tokenize
from pathlib import Path

from hydra import compose, initialize_config_dir
from omegaconf import OmegaConf

import torchrl_simmetric.config  # noqa: F401 (registers the recipes' ConfigStore nodes)
from torchrl_simmetric import schema
from torchrl_simmetric.data.dataset import CollectionSettings
from torchrl_simmetric.dqn.run import DQNRun
from torchrl_simmetric.dqn.settings import DQNSettings
from torchrl_simmetric.pretrain.settings import (
    AutoencoderSettings,
    DataSettings,
    MultiStepSettings,
    PretrainSettings,
    SingleStepSettings,
)

DOCS = Path(__file__).resolve().parent
OUT = DOCS / "configuration.md"

#: Where a recipe's key is documented: (a class or a schema dict's name, the field or entry).
#: Keys not listed are looked up by their last part in the recipe's classes, in order.
CLASSES = {
    "collect": (CollectionSettings,),
    "pretrain": (DataSettings, CollectionSettings, PretrainSettings),
    "dqn_her": (DQNRun, DQNSettings),
    "reproduce": (),
}
GROUPS = {
    "single_step": SingleStepSettings,
    "multi_step": MultiStepSettings,
    "autoencoder": AutoencoderSettings,
    "analysis": "PRETRAIN_ANALYSIS",
}
RENAMED = {  # the DQN recipe's groups flatten into DQNSettings' fields
    "collector.num_envs": "num_envs",
    "collector.steps_per_batch": "steps_per_batch",
    "exploration.eps_init": "eps_init",
    "exploration.eps_end": "eps_end",
    "exploration.eps_steps": "eps_steps",
    "exploration.schedule": "eps_schedule",
    "buffer.capacity": "capacity",
    "buffer.strategy": "strategy",
    "buffer.her_ratio": "her_ratio",
    "buffer.her_mode": "her_mode",
    "eval.every": "eval_every",
    "eval.episodes": "eval_episodes",
}
#: Keys the recipe YAML sets itself (configs/<recipe>.yaml), with what they mean.
OWN = {
    "out_dir": "the run folder the recipe writes (a new one per run by default)",
    "epsilon": "the offline data's epsilon: the env group's `dataset_epsilon` (paper A.1: 0.5 Nav2D, 0.2 point mass)",
    "total_steps": "env steps of the run (the API's `DQNSettings` has no default)",
    "overwrite": "replace a dataset of this library's already in `out_dir`",
    "seed": "the run's seed",
    "device": "cpu | cuda | cuda:N | mps",
    "progress": "progress bars and per-stage lines",
}


def _comments(source: str) -> dict[int, str]:
    """Line number -> the comment on that line, of a piece of Python source."""
    out = {}
    for token in tokenize.generate_tokens(io.StringIO(source).readline):
        if token.type == tokenize.COMMENT:
            out[token.start[0]] = token.string.lstrip("#").strip()
    return out


def _documented(lines: list[str], comments: dict[int, str], name_at) -> dict[str, str]:
    """``{name: comment}``: the comment on a name's line, else the comment lines just above it."""
    out = {}
    for number, line in enumerate(lines, start=1):
        name = name_at(line.strip())
        if not name:
            continue
        text = comments.get(number, "")
        if not text or line.strip().startswith("#"):
            above, k = [], number - 1
            while k >= 1 and lines[k - 1].strip().startswith("#"):
                above.insert(0, comments.get(k, ""))
                k -= 1
            text = " ".join(above)
        out.setdefault(name, text)
    return out


def _field_name(line: str) -> str | None:
    head = line.split(":", 1)[0]
    return head if ":" in line and head.isidentifier() and not line.startswith(("def ", "#", "class ")) else None


def class_comments(cls) -> dict[str, str]:
    source = inspect.getsource(cls)
    return _documented(source.splitlines(), _comments(source), _field_name)


def dict_comments(name: str) -> dict[str, str]:
    """The comments of the entries of the schema's module-level dict ``name``."""
    source = inspect.getsource(schema)
    lines = source.splitlines()
    start = next(i for i, line in enumerate(lines) if line.startswith(f"{name}:") or line.startswith(f"{name} ="))
    end = next(i for i in range(start + 1, len(lines)) if lines[i].startswith("}"))
    block = "\n".join(lines[start : end + 1])

    def key_at(line: str) -> str | None:
        return line.split('"')[1] if line.startswith('"') and '":' in line else None

    return _documented(block.splitlines(), _comments(block), key_at)


def _leaves(node, prefix=""):
    for key, value in node.items():
        if isinstance(value, dict):
            yield from _leaves(value, f"{prefix}{key}.")
        else:
            yield f"{prefix}{key}", value


def meaning(recipe: str, key: str) -> str:
    group, _, rest = key.partition(".")
    if rest and group in GROUPS:
        source = GROUPS[group]
        found = dict_comments(source) if isinstance(source, str) else class_comments(source)
        return found.get(rest.split(".")[0], "")
    if recipe == "reproduce" and key in schema.REPRODUCE_DEFAULTS:
        return dict_comments("REPRODUCE_DEFAULTS").get(key, "")
    name = RENAMED.get(key, key)
    for cls in CLASSES[recipe]:
        text = class_comments(cls).get(name)
        if text:
            return text
    return OWN.get(key, "")


def _shown(value) -> str:
    text = "null" if value is None else str(value).lower() if isinstance(value, bool) else str(value)
    return f"`{text}`".replace("|", "\\|")


def page() -> str:
    lines = [
        "<!-- generated by docs/make_tables.py (docs/config_reference.py); do not edit -->",
        "# Configuration reference",
        "",
        "Every key of each recipe's config, its default (as `python recipes/<recipe>.py --cfg job` prints it,",
        "with the default env group, Nav2D, and for the pretraining its default objective group) and what it",
        "means, read from the settings dataclass the key comes from (the one place each default is written;",
        "see `torchrl_simmetric/schema.py`). The env and encoder groups are `configs/env/<env>.yaml` and",
        "`configs/encoder/<env>.yaml`; `preset=` and `objective=` override these values.",
        "",
    ]
    with initialize_config_dir(config_dir=str(DOCS.parent / "configs"), version_base="1.3"):
        for recipe in ("collect", "pretrain", "dqn_her", "reproduce"):
            cfg = OmegaConf.to_container(compose(recipe), resolve=False)
            lines += [f"## `recipes/{recipe}.py`", "", "| key | default | meaning |", "|---|---|---|"]
            for key, value in _leaves(cfg):
                if key.split(".")[0] in ("env", "encoder"):
                    continue
                text = meaning(recipe, key).replace("|", "\\|")
                lines.append(f"| `{key}` | {_shown(value)} | {text} |")
            lines.append("")
    return "\n".join(lines)
