"""The docs point at what exists: every relative link resolves, every command they show names a real command,
subcommand, flag, script, entry point and node parameter, and the parameter page is what the nodes declare.

* Links: README.md, CONTRIBUTING.md, docs/*.md and results/**/README.md; a link's target must exist, and an
  anchor (``file.md#section``, ``#section``) must be a heading of the target (GitHub's slugs).
* Commands: the fenced code blocks of README.md and docs/*.md. A line (continuations joined, split at ``|``,
  ``;``, ``&&``) that starts with ``coto SUB`` needs SUB and every ``--flag`` in ``coto_cli.main``'s parser (and
  a listed value where the flag has choices); ``scripts/X`` (or ``python scripts/X``, ``python bench/X``,
  ``python -m coto_*``) needs the file, and each ``--flag`` in it; ``ros2 run PKG EXE`` needs EXE among PKG's
  entry points (``ros_ws/src/PKG/setup.py``), each ``-p name:=value`` a parameter EXE declares
  (``tests/data/parameter_descriptors.json``, as ``tests/parameter_descriptors.py`` records it, and the per-run
  ones of ``scripts/node_parameters.py``) and each ``--flag`` before ``--ros-args`` in the node's module;
  ``make T`` a Makefile target. Inputs named in them (``studies/*``, ``ros_ws/src/*``, policy files) exist.
  Nothing is run.
* ``docs/parameters.md`` is what ``python scripts/node_parameters.py --markdown`` prints now. That script builds
  every node to read what it declares, so this one check runs it in a subprocess (and is marked ``graph``);
  this module itself never imports rclpy.

Each check was seen to fail once on a planted mistake (a broken link, an unknown flag, an unknown parameter).
"""
from __future__ import annotations

import argparse
import difflib
import functools
import importlib.util
import json
import re
import shlex
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / 'scripts'))

import node_parameters  # noqa: E402  (scripts/node_parameters.py: rclpy only when it describes the nodes)
import parameter_descriptors  # noqa: E402  (tests/parameter_descriptors.py: rclpy only in describe_all)

#: Markdown files whose relative links must resolve.
LINKED = ['README.md', 'CONTRIBUTING.md', 'docs/*.md', 'results/**/README.md']
#: Markdown files whose fenced command lines must name what exists.
COMMANDS_IN = ['README.md', 'docs/*.md']
#: Per-run parameters that tests/parameter_descriptors.py leaves out of its record and node_parameters.PER_RUN
#: does not list (the live view's port: describe_all starts it on port 0).
ALSO_PER_RUN = {'live_view': {'port'}}
#: Fenced blocks whose lines are commands (by their info string; none: a plain block).
SHELL_BLOCKS = {'', 'bash', 'sh', 'shell', 'console'}
#: Words a shell line may start with before its command.
SHELL_PREFIXES = {'do', 'then', 'else', 'time', 'nohup', 'exec', 'sudo', 'env', '!'}
#: Command separators (shlex with punctuation_chars keeps them as tokens of their own).
SEPARATORS = {'|', '||', '&&', ';', '&', '(', ')', '>', '>>', '<', '2>', '2>&1', '&>'}
REGENERATE = 'python scripts/node_parameters.py --markdown > docs/parameters.md'


def markdown_files(patterns: list[str]) -> list[Path]:
    files = sorted({path for pattern in patterns for path in REPO.glob(pattern) if path.is_file()})
    assert files, f'no files match {patterns}'
    return files


def split_fences(text: str) -> tuple[list[tuple[int, str]], list[tuple[str, list[tuple[int, str]]]]]:
    """(numbered lines outside fenced code blocks, each fenced block's language and numbered lines)."""
    prose, blocks, block, fence, language = [], [], [], None, ''
    for number, line in enumerate(text.splitlines(), 1):
        opened = re.match(r'\s*(```+|~~~+)\s*([\w+-]*)', line)
        if fence is None and opened:
            fence, language, block = opened.group(1)[0] * 3, opened.group(2).lower(), []
        elif fence is not None and line.strip().startswith(fence):
            blocks.append((language, block))
            fence = None
        elif fence is not None:
            block.append((number, line))
        else:
            prose.append((number, line))
    return prose, blocks


# --- links ------------------------------------------------------------------------------------------------------

def slug(heading: str) -> str:
    """GitHub's anchor of a heading: lower case, punctuation dropped, spaces to hyphens."""
    text = re.sub(r'\[([^\]]*)\]\([^)]*\)', r'\1', heading.strip().lower())      # a link's text only
    return re.sub(r'[^\w\- ]', '', text).replace(' ', '-')


@functools.lru_cache(maxsize=None)
def anchors(path: Path) -> frozenset[str]:
    prose, _ = split_fences(path.read_text())
    seen: dict[str, int] = {}
    found = set()
    for _, line in prose:
        heading = re.match(r'#{1,6}\s+(.*?)\s*#*\s*$', line)
        if heading:
            base = slug(heading.group(1))
            found.add(base if base not in seen else f'{base}-{seen[base]}')
            seen[base] = seen.get(base, 0) + 1
        found.update(re.findall(r'<a\s+(?:name|id)="([^"]+)"', line))
    return frozenset(found)


def links(text: str) -> list[tuple[int, str]]:
    """(line, target) of every inline link and image and every reference definition outside code."""
    prose, _ = split_fences(text)
    found = []
    for number, line in prose:
        line = re.sub(r'(`+).*?\1', '', line)                                     # code spans are no links
        found += [(number, m.group(1)) for m in re.finditer(r'\]\(\s*<?([^)\s>]+)>?(?:\s+"[^"]*")?\s*\)', line)]
        found += [(number, m.group(1)) for m in re.finditer(r'^\s{0,3}\[[^\]]+\]:\s*<?(\S+?)>?(?:\s|$)', line)]
    return found


def broken_links(path: Path, text: str | None = None) -> list[str]:
    """What is wrong with the links of ``path`` (whose text is ``text``, default: the file's)."""
    problems = []
    for number, target in links(path.read_text() if text is None else text):
        if re.match(r'[a-zA-Z][a-zA-Z0-9+.-]*:', target):                         # http:, mailto:, ...
            continue
        file_part, _, anchor = target.partition('#')
        resolved = (path.parent / file_part).resolve() if file_part else path
        where = f'{path.relative_to(REPO)}:{number}: ({target})'
        if not resolved.exists():
            problems.append(f'{where} no such file {resolved.relative_to(REPO) if resolved.is_relative_to(REPO) else resolved}')
        elif anchor and resolved.suffix == '.md' and anchor.lower() not in anchors(resolved):
            problems.append(f'{where} no heading #{anchor} in {resolved.relative_to(REPO)}')
    return problems


@pytest.mark.parametrize('path', markdown_files(LINKED), ids=lambda path: str(path.relative_to(REPO)))
def test_every_relative_link_resolves(path):
    problems = broken_links(path)
    assert not problems, 'links to nothing:\n' + '\n'.join(problems)


# --- commands ---------------------------------------------------------------------------------------------------

def command_lines(path: Path) -> list[tuple[int, list[str]]]:
    """(line, tokens) of every command in the fenced blocks of ``path``: continuations joined, comments dropped,
    split at separators, leading shell words and VAR=value assignments removed."""
    _, blocks = split_fences(path.read_text())
    commands = []
    for language, block in blocks:
        if language not in SHELL_BLOCKS:
            continue
        logical: list[tuple[int, str]] = []
        for number, line in block:
            if logical and logical[-1][1].endswith('\\'):
                logical[-1] = (logical[-1][0], logical[-1][1][:-1] + ' ' + line.strip())
            else:
                logical.append((number, line.strip()))
        for number, line in logical:
            line = re.sub(r'^\$\s+', '', line)
            lexer = shlex.shlex(line, posix=True, punctuation_chars=True)
            lexer.whitespace_split = True
            try:
                tokens = list(lexer)
            except ValueError as error:
                if re.match(r'(coto|scripts/|python|ros2|make)\b', line):
                    commands.append((number, ['<unparsable>', f'{line!r}: {error}']))
                continue
            segment: list[str] = []
            for token in [*tokens, ';']:
                if token in SEPARATORS:
                    while segment and (segment[0] in SHELL_PREFIXES or re.match(r'[A-Za-z_][A-Za-z0-9_]*=', segment[0])):
                        segment.pop(0)
                    if segment:
                        commands.append((number, segment))
                    segment = []
                else:
                    segment.append(token)
    return commands


@functools.lru_cache(maxsize=None)
def coto_subcommands() -> dict[str, argparse.ArgumentParser]:
    from coto_cli.main import SUBCOMMANDS, build_parser

    parser = build_parser()
    subparsers = next(action for action in parser._actions if isinstance(action, argparse._SubParsersAction))
    for name, (module_name, _, run_name, _) in SUBCOMMANDS.items():
        # A sub-command whose module failed to import has no flags: say so rather than call every flag unknown.
        assert subparsers.choices[name].get_default('_run').__name__ == run_name, f'coto {name}: {module_name} ' \
            'does not import here'
    return dict(subparsers.choices)


def check_coto(tokens: list[str]) -> list[str]:
    subcommands = coto_subcommands()
    if len(tokens) < 2 or tokens[1].startswith('-'):
        return [] if tokens[1:2] in ([], ['--help'], ['-h']) else [f'coto needs a subcommand ({", ".join(subcommands)})']
    if tokens[1] not in subcommands:
        close = difflib.get_close_matches(tokens[1], subcommands, n=1)
        return [f'coto has no subcommand {tokens[1]!r}' + (f' (did you mean {close[0]!r}?)' if close else '')]
    sub = subcommands[tokens[1]]
    by_flag = {option: action for action in sub._actions for option in action.option_strings}
    problems = []
    for index, token in enumerate(tokens[2:], 2):
        if token == '--':
            break
        if not token.startswith('--'):
            continue
        flag, has_value, value = token.partition('=')
        action = by_flag.get(flag)
        if action is None:
            close = difflib.get_close_matches(flag, by_flag, n=1)
            problems.append(f'coto {tokens[1]} has no flag {flag}' + (f' (did you mean {close[0]}?)' if close else ''))
            continue
        if action.choices is None:
            continue
        if not has_value:
            if index + 1 >= len(tokens):
                problems.append(f'coto {tokens[1]} {flag} needs a value')
                continue
            value = tokens[index + 1]
        try:
            converted = action.type(value) if callable(action.type) else value
        except (TypeError, ValueError, argparse.ArgumentTypeError):
            converted = None
        if converted not in action.choices:
            problems.append(f'coto {tokens[1]} {flag} {value}: not one of {", ".join(map(str, action.choices))}')
    return problems


def flags_in_text(text: str, tokens: list[str], what: str) -> list[str]:
    """Each ``--flag`` of ``tokens`` must appear in ``text`` (a script's usage or argument parsing)."""
    problems = []
    for token in tokens:
        if token == '--ros-args':
            break
        if token.startswith('--') and len(token) > 2:
            flag = token.split('=', 1)[0]
            if not re.search(rf'(?<![\w-]){re.escape(flag)}(?![\w-])', text):
                problems.append(f'{what} has no {flag}')
    return problems


def check_file_command(path_token: str, tokens: list[str]) -> list[str]:
    path = REPO / path_token
    if not path.is_file():
        return [f'no such file {path_token}']
    return flags_in_text(path.read_text(errors='replace'), tokens, path_token)


def check_python(tokens: list[str]) -> list[str]:
    if len(tokens) >= 3 and tokens[1] == '-m':
        module = tokens[2]
        if not module.startswith('coto_'):
            return []                                                            # pytest, pip, ...
        package, _, rest = module.partition('.')
        candidates = [REPO / 'ros_ws' / 'src' / package / package / (rest.replace('.', '/') or '__init__')]
        files = [candidate.with_suffix('.py') for candidate in candidates] + [c / '__main__.py' for c in candidates]
        found = [file for file in files if file.is_file()]
        if not found:
            return [f'no module {module} under ros_ws/src/{package}/']
        return flags_in_text(found[0].read_text(), tokens[3:], f'python -m {module}')
    if len(tokens) >= 2 and re.match(r'(scripts|bench|tests)/', tokens[1]):
        return check_file_command(tokens[1], tokens[2:])
    return []


@functools.lru_cache(maxsize=None)
def entry_points(package: str) -> dict[str, Path]:
    """executable -> the module file of its ``main``, from ``ros_ws/src/PACKAGE/setup.py``."""
    setup = REPO / 'ros_ws' / 'src' / package / 'setup.py'
    if not setup.is_file():
        return {}
    found = re.findall(r"['\"]\s*([\w-]+)\s*=\s*([\w.]+):\w+\s*['\"]", setup.read_text())
    return {name: REPO / 'ros_ws' / 'src' / package / (module.replace('.', '/') + '.py') for name, module in found}


def node_sources(package: str, module: Path) -> str:
    """The text of a node's module and of the modules of its package it imports (where its flags are defined)."""
    text = module.read_text()
    imported = re.findall(rf'^from {package}\.(\w+) import', text, re.MULTILINE)
    return '\n'.join([text, *(path.read_text() for name in imported
                                if (path := module.parent / f'{name}.py').is_file())])


@functools.lru_cache(maxsize=None)
def declared_parameters() -> dict[tuple[str, str], set[str]]:
    """(package, executable) -> every parameter name the node declares (the recorded descriptors, the per-run
    ones, rclpy's own)."""
    recorded = json.loads(parameter_descriptors.DATA.read_text())
    names = {}
    for node, (package, _) in node_parameters.NODES.items():
        names[(package, node)] = (set(recorded.get(node, {})) | set(node_parameters.PER_RUN.get(node, {}))
                                  | ALSO_PER_RUN.get(node, set()) | parameter_descriptors.BUILT_IN)
    return names


def check_ros2_run(tokens: list[str]) -> list[str]:
    if len(tokens) < 4:
        return ['ros2 run needs a package and an executable']
    package, executable = tokens[2], tokens[3]
    executables = entry_points(package)
    if not executables:
        return [f'no package {package} with a setup.py under ros_ws/src/']
    if executable not in executables:
        return [f'{package} has no executable {executable} (setup.py: {", ".join(sorted(executables))})']
    problems = flags_in_text(node_sources(package, executables[executable]), tokens[4:], f'ros2 run {package} {executable}')
    known = declared_parameters().get((package, executable))
    arguments = tokens[tokens.index('--ros-args') + 1:] if '--ros-args' in tokens else []
    for index, token in enumerate(arguments):
        if token in ('-p', '--param') and index + 1 < len(arguments):
            name = arguments[index + 1].split(':=', 1)[0]
            if known is None:
                problems.append(f'ros2 run {package} {executable}: no recorded parameters to check -p {name} against')
            elif name not in known:
                close = difflib.get_close_matches(name, known, n=1)
                problems.append(f'ros2 run {package} {executable} declares no parameter {name}'
                                + (f' (did you mean {close[0]}?)' if close else ''))
        if token == '--params-file' and index + 1 < len(arguments):
            problems += missing_inputs([arguments[index + 1]])
    return problems


@functools.lru_cache(maxsize=None)
def make_targets() -> frozenset[str]:
    return frozenset(re.findall(r'^([\w.-]+):', (REPO / 'Makefile').read_text(), re.MULTILINE))


def missing_inputs(tokens: list[str]) -> list[str]:
    """Inputs a command names that must be in the repository: study files, package files, policy files."""
    problems = []
    for token in tokens:
        value = token.split('=', 1)[-1] if token.startswith('--') else token
        value = value.split('@', 1)[0]
        if re.search(r'[$<>{}*?\[\]]', value) or not (value.startswith(('studies/', 'ros_ws/src/'))
                                                     or (value.startswith('results/') and value.endswith('.pt'))):
            continue
        if not (REPO / value).exists():
            problems.append(f'no such file {value}')
    return problems


def check_command(tokens: list[str]) -> list[str]:
    head = tokens[0]
    if head == '<unparsable>':
        return [tokens[1]]
    if head == 'bash' and len(tokens) > 1 and tokens[1].startswith('scripts/'):
        tokens, head = tokens[1:], tokens[1]
    if head == 'coto':
        problems = check_coto(tokens)
    elif head.startswith('scripts/'):
        problems = check_file_command(head, tokens[1:])
    elif head in ('python', 'python3'):
        problems = check_python(tokens)
    elif head == 'ros2' and tokens[1:2] == ['run']:
        problems = check_ros2_run(tokens)
    elif head == 'make':
        problems = [f'the Makefile has no target {target}' for target in tokens[1:]
                    if not target.startswith('-') and '=' not in target and target not in make_targets()]
    else:
        return []
    return problems + missing_inputs(tokens[1:])


@pytest.mark.parametrize('path', markdown_files(COMMANDS_IN), ids=lambda path: str(path.relative_to(REPO)))
def test_every_command_shown_names_what_exists(path):
    problems = [f'{path.relative_to(REPO)}:{number}: {shlex.join(tokens)[:120]}\n    {problem}'
                for number, tokens in command_lines(path) for problem in check_command(tokens)]
    assert not problems, 'commands that name what does not exist:\n' + '\n'.join(problems)


def test_the_command_checks_find_planted_mistakes():
    """Not a check that passes everything: a planted unknown subcommand, flag, value, file, entry point and
    parameter are each reported, and real ones are not."""
    assert check_command(['coto', 'evaluate', '--mode', 'to', '--trials', '3']) == []
    assert check_command(['coto', 'evaluate', '--mode', 'ppo', '--policy', 'results/ppo/policy.pt']) == []
    assert 'no flag --trails' in ' '.join(check_command(['coto', 'evaluate', '--mode', 'to', '--trails', '3']))
    assert 'not one of' in ' '.join(check_command(['coto', 'evaluate', '--mode', 'both']))
    assert 'no subcommand' in ' '.join(check_command(['coto', 'evaluat']))
    assert 'no such file' in ' '.join(check_command(['coto', 'study', 'studies/none.yaml']))
    assert 'has no --no-such-flag' in ' '.join(check_command(['scripts/demo.sh', '--no-such-flag']))
    assert check_command(['ros2', 'run', 'coto_sim', 'sim', '--ros-args', '-p', 'real_time:=true']) == []
    assert 'no parameter real_tim (did you mean real_time?)' in ' '.join(
        check_command(['ros2', 'run', 'coto_sim', 'sim', '--ros-args', '-p', 'real_tim:=true']))
    assert 'no executable' in ' '.join(check_command(['ros2', 'run', 'coto_sim', 'simulator']))
    assert 'no target' in ' '.join(check_command(['make', 'demonstration']))


def test_the_link_check_finds_planted_broken_links():
    page = REPO / 'docs' / 'graph.md'
    text = ('[fine](parameters.md) [fine too](../README.md#the-two-commands)\n'
            '[planted](no-such-page.md) [planted anchor](graph.md#no-such-heading) `[code](is-no-link.md)`\n')
    problems = broken_links(page, text)
    assert len(problems) == 2, problems
    assert 'no such file docs/no-such-page.md' in problems[0] and 'no heading #no-such-heading' in problems[1]


# --- the generated parameter page -------------------------------------------------------------------------------

#: scripts/node_parameters.py --markdown, with the node descriptions built once instead of once per node.
GENERATE = ('import functools, sys; sys.path[:0] = [sys.argv[1], sys.argv[2]]; import parameter_descriptors as d; '
            'd.describe_all = functools.lru_cache(maxsize=None)(d.describe_all); import node_parameters; '
            'sys.exit(node_parameters.main(["--markdown"]))')


@pytest.mark.graph              # the generator starts every node (in a subprocess) to read what it declares
@pytest.mark.slow
def test_the_parameter_page_is_what_the_nodes_declare():
    if importlib.util.find_spec('rclpy') is None:
        pytest.skip('rclpy is not installed: the nodes cannot be described')
    result = subprocess.run([sys.executable, '-c', GENERATE, str(REPO / 'scripts'), str(REPO / 'tests')], cwd=REPO,
                            capture_output=True, text=True, timeout=300)
    assert result.returncode == 0, result.stderr[-3000:]
    page = (REPO / 'docs' / 'parameters.md').read_text()
    diff = ''.join(difflib.unified_diff(page.splitlines(True), result.stdout.splitlines(True),
                                        'docs/parameters.md', 'scripts/node_parameters.py --markdown'))
    assert page == result.stdout, f'docs/parameters.md is not what the nodes declare now; regenerate it:\n' \
                                  f'  {REGENERATE}\n{diff[:4000]}'
