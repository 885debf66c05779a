"""Full message definition texts, concatenated exactly as rosbag2 stores them in MCAP schemas.

rosbag2 (``rosbag2_cpp::LocalMessageDefinitionSource``) reads ``share/<pkg>/msg/<Type>.msg`` from the ament
index and appends every dependency, depth first, in sorted order, each once, after a newline and a delimiter:

    <root .msg text>
    ================================================================================
    MSG: std_msgs/Header
    <text of std_msgs/msg/Header.msg>
    ================================================================================
    MSG: builtin_interfaces/Time
    ...

Dependencies are the non-primitive field types found at the start of each line, qualified with the
referencing package when written without one. Without a .msg file the .idl files are used the same way with
``IDL: `` delimiters (schema encoding ``ros2idl``). No rclpy here: only files on disk.
"""
from __future__ import annotations

import os
import re
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Dict, Iterable, List, Optional, Sequence, Set, Tuple

ENCODING_MSG = 'ros2msg'
ENCODING_IDL = 'ros2idl'
ENCODING_UNKNOWN = 'unknown'

DELIMITER_LINE = '=' * 80
MAX_RECURSION_DEPTH = 50

# The regular expressions of rosbag2's local_message_definition_source.cpp.
_MSG_FIELD_TYPE = re.compile(r'(?:^|\n)\s*([a-zA-Z0-9_/]+)(?:\[[^\]]*\])?\s+')
_IDL_INCLUDE = re.compile(r'(?:^|\n)#include\s+(?:"|<)([a-zA-Z0-9_/]+)\.idl(?:"|>)')
_ROS_NAME = r'[a-zA-Z][a-zA-Z0-9_]*'
_TYPE_WITHOUT_NAMESPACE = re.compile(rf'^({_ROS_NAME})/({_ROS_NAME})$')
_TYPE_WITH_NAMESPACE = re.compile(rf'^({_ROS_NAME})/({_ROS_NAME})/({_ROS_NAME})$')
PRIMITIVE_TYPES = frozenset({'bool', 'byte', 'char', 'float32', 'float64', 'int8', 'uint8', 'int16',
                             'uint16', 'int32', 'uint32', 'int64', 'uint64', 'string'})


class DefinitionNotFoundError(LookupError):
    """No definition file for a type was found under any prefix."""


@dataclass(frozen=True)
class MessageDefinition:
    """What an MCAP schema record holds for one type: ``name``, ``encoding`` and the full ``text``."""

    topic_type: str          # e.g. "nav_msgs/msg/Odometry": the schema name
    encoding: str            # ros2msg, ros2idl, or unknown (then text is empty)
    text: str


def split_type_name(type_name: str) -> Tuple[str, str, str]:
    """``pkg/msg/Type`` or ``pkg/Type`` -> (package, interface namespace, type)."""
    match = _TYPE_WITHOUT_NAMESPACE.match(type_name)
    if match:
        return match.group(1), 'msg', match.group(2)
    match = _TYPE_WITH_NAMESPACE.match(type_name)
    if match:
        return match.group(1), match.group(2), match.group(3)
    raise ValueError(f'not a ROS interface type name (pkg/msg/Type): {type_name!r}')


def parse_msg_dependencies(text: str, package_context: str) -> Set[str]:
    """Non-primitive field types of a .msg text, qualified with ``package_context`` when written bare."""
    dependencies = set()
    for match in _MSG_FIELD_TYPE.finditer(text):
        field_type = match.group(1)
        if field_type in PRIMITIVE_TYPES:
            continue
        dependencies.add(field_type if '/' in field_type else f'{package_context}/{field_type}')
    return dependencies


def parse_idl_dependencies(text: str) -> Set[str]:
    return {match.group(1) for match in _IDL_INCLUDE.finditer(text)}


def default_search_prefixes() -> List[Path]:
    """Install prefixes holding ``share/<pkg>``: the ament index (AMENT_PREFIX_PATH), then this interpreter's
    prefix, where the ROS 2 wheels and the venv-installed interfaces live when nothing is sourced."""
    prefixes = [Path(p) for p in os.environ.get('AMENT_PREFIX_PATH', '').split(os.pathsep) if p]
    for extra in (Path(sys.prefix), Path(sys.base_prefix)):
        if extra not in prefixes:
            prefixes.append(extra)
    return prefixes


class MessageDefinitionSource:
    """Looks up and caches full definition texts. ``search_prefixes`` defaults to :func:`default_search_prefixes`;
    a package is also found next to its importable Python module (``<prefix>/lib/pythonX/site-packages/pkg``)."""

    def __init__(self, search_prefixes: Optional[Sequence[Path]] = None,
                 warn: Callable[[str], None] = lambda message: None):
        self._prefixes = list(search_prefixes) if search_prefixes is not None else default_search_prefixes()
        self._warn = warn
        self._share_dirs: Dict[str, Optional[Path]] = {}
        self._texts: Dict[Tuple[str, str], str] = {}
        self._full_texts: Dict[str, MessageDefinition] = {}

    def share_directory(self, package: str) -> Optional[Path]:
        if package not in self._share_dirs:
            self._share_dirs[package] = self._find_share_directory(package)
        return self._share_dirs[package]

    def _find_share_directory(self, package: str) -> Optional[Path]:
        for prefix in self._prefixes:
            candidate = prefix / 'share' / package
            if candidate.is_dir():
                return candidate
        # An interface package installed into a Python environment: walk up from its module to the prefix.
        module = sys.modules.get(package)
        locations: Iterable[str] = getattr(module, '__path__', None) or []
        if not locations:
            import importlib.util
            try:
                spec = importlib.util.find_spec(package)
            except (ImportError, ValueError):
                spec = None
            locations = list(spec.submodule_search_locations or []) if spec else []
        for location in locations:
            for parent in Path(location).resolve().parents:
                candidate = parent / 'share' / package
                if candidate.is_dir():
                    return candidate
        return None

    def _load(self, type_name: str, extension: str) -> str:
        key = (type_name, extension)
        if key not in self._texts:
            package, namespace, name = split_type_name(type_name)
            share = self.share_directory(package)
            path = share / namespace / f'{name}{extension}' if share else None
            if path is None or not path.is_file():
                raise DefinitionNotFoundError(type_name)
            # Bytes as on disk (newline translation off): the schema must be the file's text.
            with open(path, encoding='utf-8', newline='') as handle:
                self._texts[key] = handle.read()
        return self._texts[key]

    def _full_text(self, root_type: str, extension: str, delimiter_tag: str) -> str:
        seen: Set[str] = set()

        def dependencies_of(type_name: str, text: str) -> List[str]:
            if extension == '.msg':
                return sorted(parse_msg_dependencies(text, split_type_name(type_name)[0]))
            return sorted(parse_idl_dependencies(text))

        def append_recursive(type_name: str, depth: int) -> str:
            if depth <= 0:
                raise RecursionError(f'reached the maximum depth resolving the definition of {root_type}')
            text = self._load(type_name, extension)
            parts = [text]
            for dependency in dependencies_of(type_name, text):
                if dependency not in seen:
                    seen.add(dependency)
                    parts.append(f'\n{DELIMITER_LINE}\n{delimiter_tag}: {dependency}\n')
                    parts.append(append_recursive(dependency, depth - 1))
            return ''.join(parts)

        return append_recursive(root_type, MAX_RECURSION_DEPTH)

    def get(self, topic_type: str) -> MessageDefinition:
        """The definition rosbag2 would store for ``topic_type`` (``pkg/msg/Type``). Never raises for a missing
        definition: like rosbag2 it then records the type with encoding ``unknown`` and an empty text."""
        cached = self._full_texts.get(topic_type)
        if cached is not None:
            return cached
        try:
            split_type_name(topic_type)
        except ValueError as error:
            self._warn(f'{error}; its schema is left empty')
            definition = MessageDefinition(topic_type, ENCODING_UNKNOWN, '')
        else:
            try:
                definition = MessageDefinition(topic_type, ENCODING_MSG,
                                               self._full_text(topic_type, '.msg', 'MSG'))
            except DefinitionNotFoundError as missing:
                try:
                    text = self._full_text(topic_type, '.idl', 'IDL')
                    definition = MessageDefinition(
                        topic_type, ENCODING_IDL, f'{DELIMITER_LINE}\nIDL: {topic_type}\n{text}')
                    self._warn(f'no .msg definition for {missing}, used the .idl files')
                except DefinitionNotFoundError as idl_missing:
                    self._warn(f'no .msg or .idl definition found for {idl_missing} (needed by {topic_type}) '
                               f'under {[str(p) for p in self._prefixes]}; its schema is left empty')
                    definition = MessageDefinition(topic_type, ENCODING_UNKNOWN, '')
        self._full_texts[topic_type] = definition
        return definition
