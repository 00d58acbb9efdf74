"""Every command that README.md and docs/ show still works as written.

The pages are read as Markdown: fenced code blocks, indented code blocks and inline code
(a span may run over a line break). Each `python experiments/<script>.py ...` found there is
split as a shell would split it (shlex: quotes, `\\` continuations, `#` comments, `&`, `&&`,
`;`), its placeholders (`<folder>`, `<date>`, ...) are given a value, and then:
- a Hydra script's config is composed with the command's overrides (Hydra's compose API, the
  script's own `config_name`), point by point for a multirun (`-m a=1,2 b=x,y`, and the
  sweeper's params of a preset), and checked by the script's own config check (`check` or
  `validate`, else `config.validate`), which names a key out of range; nothing is run or
  compiled;
- any other script (argparse or plain argv) must exist and define every `--option` used.
`python benchmarks/<script>.py` commands get the second check. A failure names the page and
the line of every place that shows the command. The pages' relative links are checked too:
the file exists, and so does the heading a `#fragment` names.
"""

from __future__ import annotations

import dataclasses
import importlib
import itertools
import pathlib
import re
import shlex

import pytest
from hydra import compose, initialize_config_dir
from hydra.core.global_hydra import GlobalHydra
from hydra.core.override_parser.overrides_parser import OverridesParser
from omegaconf import OmegaConf, open_dict

ROOT = pathlib.Path(__file__).resolve().parents[1]
PAGES = [ROOT / "README.md", *sorted((ROOT / "docs").rglob("*.md"))]
COMMAND = re.compile(r"(?:^|(?<=\s))(?:\S*/)?python3?\s+((?:experiments|benchmarks)/[\w/]+\.py)\b")
PLACEHOLDER = re.compile(r"(?:([+~]?[\w.]+)=)?<[A-Za-z][^<>\n]*>")
# a placeholder's value where a plain one would not pass the config check
PLACEHOLDER_VALUES = {"weights.file": str(ROOT / "docs" / "data" / "short_horizon_weights.json")}
PYTHON = re.compile(r"(?:\S*/)?python3?")
PARSER = OverridesParser.create()
SHELL_ENDS = {"&", "&&", ";", "|", "||", ">", ">>", "2>&1"}


@dataclasses.dataclass(frozen=True)
class Command:
    page: str  # relative to the repository
    line: int  # 1-based, where the command starts
    text: str  # as written on the page

    def __str__(self) -> str:
        return f"{self.page}:{self.line}: {self.text}"


def _code_spans(text: str, first_line: int):
    """(line, content) of each inline code span of a stretch of prose; a span may cross a
    line break but not a blank line."""
    for m in re.finditer(r"(`+)((?:(?!\n[ \t]*\n).)+?)\1", text, re.S):
        yield first_line + text.count("\n", 0, m.start()), " ".join(m.group(2).split())


def _pieces(page: pathlib.Path):
    """(line, text) of every code block line (continuations joined) and inline code span."""
    lines = page.read_text().splitlines()
    fence, prose, prose_start, pending = None, [], 1, None
    blank_before = True
    for number, line in enumerate(lines, 1):
        stripped = line.strip()
        if fence is None and stripped.startswith(("```", "~~~")):
            yield from _code_spans("\n".join(prose), prose_start)
            prose, fence = [], stripped[:3]
            continue
        if fence is not None:
            if stripped.startswith(fence):
                fence, prose_start = None, number + 1
                continue
            code = line
        elif line.startswith("    ") and "`" not in line and (blank_before or pending):
            code = line  # an indented code block
        else:
            if not prose:
                prose_start = number
            prose.append(line)
            blank_before = not stripped
            continue
        if pending is not None:
            start, text = pending
            text += " " + code.strip()
        else:
            start, text = number, code.strip()
        if text.endswith("\\"):
            pending = (start, text[:-1])
        else:
            pending = None
            yield start, text
    yield from _code_spans("\n".join(prose), prose_start)


def documented_commands() -> list[Command]:
    commands = []
    for page in PAGES:
        for line, text in _pieces(page):
            for m in COMMAND.finditer(text):
                command = text[m.start() :].strip()
                commands.append(Command(str(page.relative_to(ROOT)), line, command))
    return commands


def _words(command: str) -> list[str]:
    """The shell words of a command, up to the end of its first simple command."""
    lexer = shlex.shlex(command, posix=True, punctuation_chars=";&|>")
    lexer.whitespace_split = True
    lexer.commenters = "#"
    words = []
    for word in lexer:
        if word in SHELL_ENDS or word.startswith(("&", ";", "|", ">")):
            break
        words.append(word)
    return words


def _fill(command: str) -> str:
    """The command with its placeholders given a value: their key's (PLACEHOLDER_VALUES) or 0."""

    def value(m: re.Match) -> str:
        key = (m.group(1) or "").lstrip("+~")
        return (m.group(1) + "=" if m.group(1) else "") + PLACEHOLDER_VALUES.get(key, "0")

    return PLACEHOLDER.sub(value, command)


def _hydra_config_name(script: pathlib.Path) -> str | None:
    m = re.search(r"@hydra\.main\([^)]*config_name=\"(\w+)\"", script.read_text())
    return m.group(1) if m else None


def _points(overrides: list[str], multirun: bool, preset_params) -> list[list[str]]:
    """The overrides of each run: one list, or for a multirun the product of every sweep (the
    command line's and the sweeper's `params` of a preset the command line does not set)."""
    if not multirun:
        return [overrides]
    given = PARSER.parse_overrides(overrides)
    keys = {o.key_or_group for o in given}
    extra = [f"{k}={v}" for k, v in (preset_params or {}).items() if k not in keys]
    choices = []
    for o in [*given, *PARSER.parse_overrides(extra)]:
        if o.is_sweep_override():
            prefix = o.get_key_element()
            choices.append([f"{prefix}={v}" for v in o.sweep_string_iterator()])
        else:
            choices.append([o.input_line])
    return [list(point) for point in itertools.product(*choices)]


def _check_hydra(script: pathlib.Path, config_name: str, words: list[str]) -> None:
    """Compose and check every run of the command."""
    module = importlib.import_module(f"experiments.{script.stem}")
    config = importlib.import_module("experiments.config")
    multirun = any(w in ("-m", "--multirun") for w in words)
    overrides = [w for w in words if w not in ("-m", "--multirun")]
    flags = [w for w in overrides if w.startswith("-")]
    assert not flags, f"options Hydra would not take as overrides: {flags}"
    check = getattr(module, "check", None) or getattr(module, "validate", None)
    GlobalHydra.instance().clear()
    with initialize_config_dir(config_dir=str(ROOT / "conf"), version_base=None):
        params = None
        if multirun:  # a preset may bring sweeps of its own: hydra.sweeper.params
            parsed = PARSER.parse_overrides(overrides)
            fixed = [w for w, o in zip(overrides, parsed) if not o.is_sweep_override()]
            base = compose(config_name=config_name, overrides=fixed, return_hydra_config=True)
            params = base.hydra.sweeper.params
            params = OmegaConf.to_container(params) if params else {}
        points = _points(overrides, multirun, params)
        for point in points:
            cfg = compose(config_name=config_name, overrides=point)
            with open_dict(cfg):
                cfg.pop("hydra", None)
            typed = OmegaConf.to_object(cfg)
            (check or config.validate)(typed)


def _check_plain(script: pathlib.Path, words: list[str]) -> None:
    """An argparse script defines each `--option` the command uses."""
    source = script.read_text()
    for option in (w.split("=", 1)[0] for w in words if w.startswith("--")):
        assert f'"{option}"' in source, f"{script.name} has no option {option}"


def _script_and_args(command: Command) -> tuple[str, tuple[str, ...]]:
    words = _words(_fill(command.text))
    start = next(i for i, w in enumerate(words[:-1]) if PYTHON.fullmatch(w))
    return words[start + 1], tuple(words[start + 2 :])


COMMANDS = documented_commands()
# each distinct command once, with every place that shows it
WHERE: dict[tuple[str, tuple[str, ...]], list[Command]] = {}
for _command in COMMANDS:
    WHERE.setdefault(_script_and_args(_command), []).append(_command)


def test_the_pages_show_commands():
    scripts = {script for script, _ in WHERE}
    assert len(WHERE) > 20 and "experiments/track.py" in scripts, scripts


@pytest.mark.parametrize("key", list(WHERE), ids=[str(c[0]) for c in WHERE.values()])
def test_documented_command_composes(key):
    script_path, args = key
    script = ROOT / script_path
    try:
        assert script.is_file(), f"no script {script_path}"
        assert not any(w in ("...", "…") for w in args), "an elided command: write it in full"
        name = _hydra_config_name(script) if script.parent.name == "experiments" else None
        if name is None:
            _check_plain(script, list(args))
        else:
            _check_hydra(script, name, list(args))
    except Exception as err:  # where the pages show it, then why it fails
        why = " / ".join(str(err).strip().splitlines()[:3])
        where = "\n".join(str(c) for c in WHERE[key])
        pytest.fail(f"{where}\n  → {type(err).__name__}: {why}", False)


def _anchor(heading: str) -> str:
    """GitHub's anchor of a heading: lower case, punctuation dropped, spaces to hyphens."""
    text = re.sub(r"\[([^\]]*)\]\([^)]*\)", r"\1", heading.strip().lower())
    return re.sub(r"[^\w\- ]", "", text).replace(" ", "-")


def _prose(page: pathlib.Path) -> str:
    """The page with its fenced code blocks blanked (their lines kept, so numbers stay)."""
    blank = lambda m: "\n" * m.group().count("\n")
    return re.sub(r"```.*?```", blank, page.read_text(), flags=re.S)


def test_links_between_the_pages_resolve():
    """Every relative link of README.md and docs/ names a file that exists and, with a
    `#fragment`, a heading of that page."""
    broken = []
    for page in PAGES:
        prose = _prose(page)
        for m in re.finditer(r"\]\(([^)\s]+)\)", prose):
            target = m.group(1)
            if re.match(r"[a-z]+:", target):
                continue
            path, _, fragment = target.partition("#")
            file = (page.parent / path).resolve() if path else page
            where = f"{page.relative_to(ROOT)}:{prose.count(chr(10), 0, m.start()) + 1}"
            if not file.exists():
                broken.append(f"{where}: no file {path}")
            elif fragment and file.suffix == ".md":
                headings = re.findall(r"^#+ (.+)$", _prose(file), flags=re.M)
                if fragment not in {_anchor(h) for h in headings}:
                    broken.append(f"{where}: no heading #{fragment} in {path or page.name}")
    assert not broken, "\n".join(broken)
