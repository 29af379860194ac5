"""Every shell command in the documentation's code blocks is still a command (issue 24 item 7).

README.md and the topic pages under docs/ (:mod:`doc_pages`) show commands in fenced blocks
(```bash, ```sh, or plain ``` whose first line is a command). Nothing is executed here; each line
is checked against what it calls, so a renamed flag, sub-command, parameter or file fails:

- ``maxdt ...`` / ``.venv/bin/maxdt ...``: parsed by the real CLI parser
  (:func:`maxdt_ros.cli.build_parser`), once with every ``[optional]`` part of a synopsis line
  and once without; ``maxdt align`` lines also build their transfer config (``--config`` read, the
  flags' combination checked, as the command does before it reads any bag).
- ``python benchmarks/X.py --flags``: the file exists and its argparse takes every flag (the
  benchmarks build their parser inside ``main``: the flags of its ``add_argument`` calls, read
  from the source; a flag not found so is looked for in ``X.py --help``).
- ``make T``: the Makefile has the target T.
- ``ros2 run maxdt_ros EXE ...``: EXE is a ROS executable of setup.py, each ``-p name:=`` is a
  parameter its ``<node>_params.py`` declares, each ``--params-file`` exists.
- the ROS 2 command-line tools (``ros2 bag``, ``ros2 topic``): not this package's; listed in
  :data:`NOT_CHECKED` with the reason.

Plain blocks that are not commands (a file tree, a diagram) are listed in :data:`NOT_SHELL`.
"""

from __future__ import annotations

import ast
import importlib
import itertools
import re
import shlex
import subprocess
import sys
from pathlib import Path

import pytest

from doc_pages import REPO, page_paths

SHELL_LANGS = {"bash", "sh", "shell", "console"}
#: a plain ``` block is a shell block when its first line starts with one of these
COMMAND_WORDS = ("maxdt", ".venv/bin/maxdt", "python", ".venv/bin/python", "make", "ros2")
#: plain blocks that are not commands: (page, first line's start) -> why
NOT_SHELL = {
    ("development.md", "maxdt_ros/core/"): "the package's file tree",
    ("graph.md", "/source_sim/simulator"): "the node graph's diagram",
}
#: command lines that are not checked: (page, line's start) -> why
NOT_CHECKED = {
    ("bags.md", "ros2 bag info"): "the ROS 2 CLI's `ros2 bag` (a ROS 2 install's, not this package's)",
    ("bags.md", "ros2 bag play"): "the ROS 2 CLI's `ros2 bag` (a ROS 2 install's, not this package's)",
    ("graph.md", "ros2 topic pub"): "the ROS 2 CLI's `ros2 topic`; its message is checked by test_node_cli's "
                                    "quadrotor test",
    ("graph.md", "ros2 topic echo"): "the ROS 2 CLI's `ros2 topic`",
}
#: synopsis placeholders (README's command table) and a value each parses with
PLACEHOLDERS = {"CONFIG": "demo", "NAME": "sm_to_sm", "N": "2", "DIR": "out", "J": "2",
                "RESULTS_JSON": "results.json"}
#: tokens that end the command (a redirection, a pipe, a second command)
ENDS = (">", ">>", "2>", "2>&1", "|", "&&", ";")


def _blocks():
    """(page, first line number, lines) of every shell block, README first."""
    out = []
    for path in page_paths():
        lines = path.read_text().splitlines()
        i = 0
        while i < len(lines):
            m = re.match(r"^\s*```(\w*)\s*$", lines[i])
            if not m:
                i += 1
                continue
            j = i + 1
            while not re.match(r"^\s*```\s*$", lines[j]):
                j += 1
            body = lines[i + 1:j]
            first = next((ln.strip() for ln in body if ln.strip()), "")
            lang = m.group(1)
            if lang in SHELL_LANGS or (lang == "" and first.split(" ")[0] in COMMAND_WORDS):
                out.append((path.name, i + 2, body))
            elif lang == "":
                known = [k for k in NOT_SHELL if k[0] == path.name and first.startswith(k[1])]
                assert known, (f"{path.name}:{i + 1}: a plain ``` block that is neither a command nor listed in "
                               f"NOT_SHELL: mark it ```bash or list it ({first[:60]!r})")
            i = j + 1
    return out


def _command_lines():
    """(page:line, text) of every command: continuation lines joined, comment-only lines left out."""
    out = []
    for name, start, body in _blocks():
        joined, at = "", None
        for k, ln in enumerate(body):
            if at is None:
                at = start + k
            if ln.rstrip().endswith("\\"):
                joined += ln.rstrip()[:-1] + " "
                continue
            joined += ln
            if shlex.split(joined, comments=True):
                out.append((f"{name}:{at}", joined.strip()))
            joined, at = "", None
    return out


LINES = _command_lines()


def _argv(text: str) -> list[str]:
    argv = shlex.split(text, comments=True)
    for i, tok in enumerate(argv):
        if tok in ENDS or tok.startswith((">", "2>")):
            return argv[:i]
    return argv


def _kind(where: str, text: str) -> str:
    page = where.split(":")[0]
    argv = _argv(text)
    if any(page == p and text.startswith(s) for p, s in NOT_CHECKED):
        return "not_checked"
    if argv[0] in ("maxdt", ".venv/bin/maxdt"):
        return "maxdt"
    if argv[0] in ("python", ".venv/bin/python") and len(argv) > 1 and argv[1].startswith("benchmarks/"):
        return "benchmark"
    if argv[0] == "make":
        return "make"
    if argv[:3] == ["ros2", "run", "maxdt_ros"]:
        return "ros2_run"
    return "unknown"


def _synopsis_variants(argv: list[str]) -> list[list[str]]:
    """A synopsis line's argument lists: with every [optional] part and without any; ``A|B``: each
    alternative; placeholders replaced by :data:`PLACEHOLDERS`."""
    toks, optional, depth = [], [], 0
    for tok in argv:
        depth += tok.count("[")
        optional.append(depth > 0)
        depth -= tok.count("]")
        toks.append(tok.strip("[]"))
    variants = []
    for keep_optional in (True, False):
        kept = [t for t, o in zip(toks, optional) if keep_optional or not o]
        for combo in itertools.product(*[t.split("|") if "|" in t else [t] for t in kept]):
            out = []
            for t in combo:
                if re.fullmatch(r"[A-Z][A-Z_]*", t):
                    assert t in PLACEHOLDERS, f"placeholder {t}: add a value for it to PLACEHOLDERS"
                    t = PLACEHOLDERS[t]
                out.append(t)
            if out not in variants:
                variants.append(out)
    return variants


def test_the_docs_have_the_commands_this_test_knows():
    kinds = {}
    for where, text in LINES:
        kinds.setdefault(_kind(where, text), []).append(where)
    assert "unknown" not in kinds, ("command lines of no known kind (check them here or list them in "
                                    f"NOT_CHECKED with the reason): {kinds.get('unknown')}")
    assert len(kinds["maxdt"]) >= 10 and kinds["benchmark"] and kinds["make"] and kinds["ros2_run"], kinds
    for key in NOT_CHECKED:  # no stale entry
        assert any(w.split(":")[0] == key[0] and t.startswith(key[1]) for w, t in LINES), f"NOT_CHECKED {key}: no such line"


def _of(kind):
    return [pytest.param(w, t, id=w) for w, t in LINES if _kind(w, t) == kind]


@pytest.mark.parametrize("where, text", _of("maxdt"))
def test_maxdt_line_parses_with_the_real_cli(where, text, capsys, monkeypatch):
    from maxdt_ros.cli import build_parser

    monkeypatch.chdir(REPO)  # the docs' paths are the repository's

    for argv in _synopsis_variants(_argv(text)[1:]):
        try:
            args = build_parser().parse_args(argv)
        except SystemExit:
            pytest.fail(f"{where}: `maxdt {' '.join(argv)}` does not parse: {capsys.readouterr().err.strip()}")
        for tok in argv:
            if tok.startswith(("config/", "benchmarks/")):
                assert (REPO / tok).exists(), f"{where}: {tok}: no such file"
        if args.command == "align":
            from maxdt_ros.cli.align import _transfer_config

            _transfer_config(args)  # reads --config, checks the flags' combination


def _argparse_flags(script: Path) -> set[str]:
    """The ``--flags`` of every ``add_argument`` call with literal option strings in ``script``."""
    flags = {"--help"}
    for node in ast.walk(ast.parse(script.read_text())):
        if isinstance(node, ast.Call) and getattr(node.func, "attr", "") == "add_argument":
            flags |= {a.value for a in node.args if isinstance(a, ast.Constant) and isinstance(a.value, str)
                      and a.value.startswith("--")}
    return flags


@pytest.fixture(scope="module")
def benchmark_flags():
    """Every benchmark the docs run: the flags its ``add_argument`` calls name (read, not imported:
    fast); a script whose docs flags are not all found so is asked by ``--help`` (started side by
    side), which knows flags built at run time too."""
    lines = [_argv(t) for w, t in LINES if _kind(w, t) == "benchmark"]
    scripts = sorted({a[1] for a in lines})
    for s in scripts:
        assert (REPO / s).is_file(), f"{s}: no such benchmark"
    flags = {s: _argparse_flags(REPO / s) for s in scripts}
    ask = [s for s in scripts if any(t.split("=")[0] not in flags[s] for a in lines if a[1] == s
                                     for t in a[2:] if t.startswith("--"))]
    procs = {s: subprocess.Popen([sys.executable, s, "--help"], cwd=REPO, stdout=subprocess.PIPE,
                                 stderr=subprocess.PIPE, text=True) for s in ask}
    for s, p in procs.items():
        out, err = p.communicate(timeout=60)
        assert p.returncode == 0, f"{s} --help: exit {p.returncode}: {err[-2000:]}"
        flags[s] |= set(re.findall(r"(?<![\w-])(--[A-Za-z][\w-]*)", out))
    return flags


@pytest.mark.parametrize("where, text", _of("benchmark"))
def test_benchmark_line_names_its_scripts_flags(where, text, benchmark_flags):
    argv = _argv(text)
    known = benchmark_flags[argv[1]]
    assert "--help" in known
    for tok in argv[2:]:
        if tok.startswith("--"):
            assert tok.split("=")[0] in known, f"{where}: {argv[1]} has no flag {tok} ({sorted(known)})"


@pytest.mark.parametrize("where, text", _of("make"))
def test_make_line_names_a_makefile_target(where, text):
    targets = set(re.findall(r"^([A-Za-z0-9_.-]+):", (REPO / "Makefile").read_text(), re.M))
    for t in _argv(text)[1:]:
        if not t.startswith("-") and "=" not in t:
            assert t in targets, f"{where}: make {t}: no such target ({sorted(targets)})"


def _ros_executables() -> dict[str, str]:
    tree = ast.parse((REPO / "setup.py").read_text())
    for node in ast.walk(tree):
        if isinstance(node, ast.Assign) and any(getattr(t, "id", "") == "ROS_EXECUTABLES" for t in node.targets):
            return ast.literal_eval(node.value)
    raise AssertionError("setup.py: no ROS_EXECUTABLES")


@pytest.mark.parametrize("where, text", _of("ros2_run"))
def test_ros2_run_line_names_an_executable_and_its_parameters(where, text):
    argv = _argv(text)
    exe = argv[3]
    executables = _ros_executables()
    assert exe in executables, f"{where}: ros2 run maxdt_ros {exe}: no such executable ({sorted(executables)})"
    module = executables[exe].split(":")[0]
    try:
        declared = {p.name for p in importlib.import_module(module + "_params").PARAMETERS}
    except ModuleNotFoundError:
        declared = None  # (gym_simulator: its parameters come from the task file; test_tasks_doc runs its line)
    rest = argv[4:]
    assert not rest or rest[0] == "--ros-args", f"{where}: arguments before --ros-args: {rest}"
    for flag, value in zip(rest, rest[1:]):
        if flag == "-p":
            name = value.split(":=")[0]
            assert ":=" in value, f"{where}: -p {value}: expected name:=value"
            if declared is not None and not (exe == "simulator" and name.startswith("params.")):
                assert name in declared, f"{where}: {exe} declares no parameter {name!r}"
        elif flag == "--params-file":
            assert (REPO / value).is_file(), f"{where}: --params-file {value}: no such file"
