"""The docs: the site builds with `mkdocs build --strict` (a broken link or anchor, a missing image, a
page left out of the nav, or an API page that cannot be collected fails it), every name in a
documented module's `__all__` is on its API page, and the README stays short and keeps the test
command that CI extracts."""

import ast
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
README_MAX_LINES = 200
TEST_COMMAND = re.compile(r"<!-- test-command -->\n```bash\n(?P<cmd>[^\n`]+)\n```\n<!-- /test-command -->")


@pytest.fixture(scope="module")
def site(tmp_path_factory) -> Path:
    pytest.importorskip("mkdocs", reason="the docs extra is not installed (pip install -e '.[docs]')")
    out = tmp_path_factory.mktemp("site")
    env = dict(os.environ, NO_MKDOCS_2_WARNING="1")
    cmd = [sys.executable, "-m", "mkdocs", "build", "--strict", "--site-dir", str(out)]
    proc = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, env=env, timeout=600)
    assert proc.returncode == 0, "mkdocs build --strict failed:\n" + proc.stdout + proc.stderr
    return out


@pytest.mark.slow
def test_mkdocs_build_strict(site):
    assert (site / "index.html").exists()
    assert (site / "api" / "objectives" / "index.html").exists()


def _module_path(module: str) -> Path | None:
    """The source file of a dotted module name in this checkout; None if it names no module."""
    base = ROOT.joinpath(*module.split("."))
    for path in (base / "__init__.py", base.with_suffix(".py")):
        if path.is_file():
            return path
    return None


def _module_all(module: str) -> list[str]:
    """A module's `__all__`, read from its source without importing it."""
    path = _module_path(module)
    for node in ast.parse(path.read_text()).body:
        if isinstance(node, ast.Assign) and any(getattr(t, "id", None) == "__all__" for t in node.targets):
            return list(ast.literal_eval(node.value))
    return []


@pytest.mark.slow
def test_api_pages_cover_every_public_name(site):
    missing = []
    for page in sorted((ROOT / "docs" / "api").glob("*.md")):
        html = (site / "api" / (page.stem if page.stem != "index" else "") / "index.html").read_text()
        for module in re.findall(r"^::: (\S+)$", page.read_text(), flags=re.MULTILINE):
            if _module_path(module) is None:
                continue  # an attribute rendered on its own (e.g. torchrl_simmetric.__version__)
            missing += [
                f"{module}.{name} ({page.name})" for name in _module_all(module) if f'id="{module}.{name}"' not in html
            ]
    assert not missing, "names in __all__ without an entry on their API page:\n" + "\n".join(missing)


def test_every_subpackage_has_an_api_page():
    documented = set()
    for page in (ROOT / "docs" / "api").glob("*.md"):
        documented |= set(re.findall(r"^::: (\S+)$", page.read_text(), flags=re.MULTILINE))
    package = ROOT / "torchrl_simmetric"
    wanted = {f"torchrl_simmetric.{p.parent.name}" for p in package.glob("*/__init__.py")}
    wanted |= {
        f"torchrl_simmetric.{p.stem}"
        for p in package.glob("*.py")
        if p.stem != "__init__" and _module_all(f"torchrl_simmetric.{p.stem}")
    }
    assert not wanted - documented, f"no docs/api page has `::: name` for {sorted(wanted - documented)}"


def test_readme_is_short_and_keeps_the_test_command():
    text = (ROOT / "README.md").read_text()
    lines = text.count("\n") + (not text.endswith("\n"))
    assert lines <= README_MAX_LINES, f"README.md has {lines} lines (at most {README_MAX_LINES}): move detail to docs/"
    match = TEST_COMMAND.search(text)
    assert match, "README.md lost the <!-- test-command --> block that .ci/run extracts"
    assert "pytest" in match["cmd"]


@pytest.mark.slow
def test_the_generated_results_tables_are_up_to_date():
    proc = subprocess.run(
        [sys.executable, str(ROOT / "docs" / "make_tables.py"), "--check"], cwd=ROOT, capture_output=True, text=True
    )
    assert proc.returncode == 0, proc.stdout + proc.stderr


def test_a_fig2_verdict_follows_from_the_aucs():
    """An init leads when it is LEADS_BY standard errors of the difference above each other init;
    no verdict without all three inits and two seeds of each."""
    sys.path.insert(0, str(ROOT / "docs"))
    from make_tables import LEADS_BY, fig2_verdict

    se = 0.01
    gap = LEADS_BY * (2 * se**2) ** 0.5  # exactly LEADS_BY standard errors of the difference
    lead = {"multi_step": (0.5, se, 5), "single_step": (0.5 - 1.01 * gap, se, 5), "none": (0.3, se, 5)}
    assert fig2_verdict(lead)[0] == "**reproduced**: multi-step leads"
    close = {**lead, "single_step": (0.5 - 0.99 * gap, se, 5)}
    assert "no init leads" in fig2_verdict(close)[0] and "above single-step" in fig2_verdict(close)[1]
    other = {**lead, "single_step": (0.7, se, 5)}
    assert fig2_verdict(other)[0] == "**not reproduced**: single-step leads"
    assert fig2_verdict({**lead, "none": (0.3, 0.0, 1)})[0].startswith("incomplete")
    no_single = {k: v for k, v in lead.items() if k != "single_step"}
    assert fig2_verdict(no_single)[0] == "incomplete (single-step: no runs yet)"


def test_an_inline_number_is_rewritten_from_its_json(tmp_path):
    """A prose number names its JSON file and key: a stale value is replaced by the file's, a
    ``KEY/KEY`` is a ratio (and ``600/KEY/KEY`` a literal divided by each), a Fig. 2 summary gets
    the standard errors of each difference, and a key that is not in the file is refused with the
    key named."""
    sys.path.insert(0, str(ROOT / "docs"))
    import json

    from make_tables import with_numbers

    (tmp_path / "r.json").write_text(json.dumps({"a": {"b": [0.25, 0.5]}, "c": 8.0}))
    (tmp_path / "f.json").write_text(json.dumps({"multi_step": {"auc": [0.6, 0.03]}, "none": {"auc": [0.5, 0.04]}}))
    page = (
        "x <!--n r.json a.b.1 .2f-->9.99<!--/n--> y <!--n r.json c/a.b.0 .1f-->0<!--/n--> "
        "z <!--n f.json lead.multi_step.none .2f-->?<!--/n--> w <!--n r.json 600/c/a.b.0 .0f-->0<!--/n-->"
    )
    out = with_numbers(page, docs=tmp_path)
    assert out == (
        "x <!--n r.json a.b.1 .2f-->0.50<!--/n--> y <!--n r.json c/a.b.0 .1f-->32.0<!--/n--> "
        "z <!--n f.json lead.multi_step.none .2f-->2.00<!--/n-->"  # 0.1 / sqrt(0.03^2 + 0.04^2)
        " w <!--n r.json 600/c/a.b.0 .0f-->300<!--/n-->"  # a literal, divided by each part in turn
    )
    assert with_numbers(out, docs=tmp_path) == out
    with pytest.raises(KeyError, match="'a.x'"):
        with_numbers("<!--n r.json a.x .2f-->1<!--/n-->", docs=tmp_path)
    with pytest.raises(FileNotFoundError, match="missing.json"):
        with_numbers("<!--n missing.json a .2f-->1<!--/n-->", docs=tmp_path)
